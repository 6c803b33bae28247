// renderd/assemble.cc — pasting, shading and compositing a distributed frame (renderd/assemble.h).
#include "renderd/assemble.h"

#include <algorithm>
#include <cstring>

namespace shastra {

ImageAssembler::ImageAssembler(const RenderSettings& s, const ViewGeometry& geo, const std::vector<Rect>& expected)
    : settings_(s), geometry_(geo) {
  whole_.rect = {0, 0, s.width, s.height};
  const size_t n = static_cast<size_t>(s.width) * s.height;
  whole_.rgba.assign(n * 4, 0);
  whole_.depth.assign(n, kNoDepth);
  shaded_rgba_.assign(n * 4, 0);
  // "Nothing hit" over the background, everywhere until shaded.
  const uint8_t none[4] = {0, 0, 0, 0};
  uint8_t bg[4];
  CompositeInto(none, 1, s.background, bg);
  final_rgba_.resize(n * 4);
  for (size_t i = 0; i < n; ++i) std::memcpy(&final_rgba_[i * 4], bg, 4);
  known_.assign(n, 1);
  shaded_.assign(n, 1);
  for (const Rect& r : expected) {
    for (int y = r.y; y < r.y + r.h; ++y) {
      std::fill_n(&known_[static_cast<size_t>(y) * s.width + r.x], r.w, 0);
      std::fill_n(&shaded_[static_cast<size_t>(y) * s.width + r.x], r.w, 0);
    }
  }
  shaded_count_ = static_cast<size_t>(std::count(shaded_.begin(), shaded_.end(), 1));
}

bool ImageAssembler::Ready(int x, int y) const {
  // ShadeZBuffer reads the pixel and its four neighbours.
  const int w = settings_.width, h = settings_.height;
  auto known = [&](int px, int py) {
    return px < 0 || py < 0 || px >= w || py >= h || known_[static_cast<size_t>(py) * w + px];
  };
  if (settings_.shading != Shading::kZBuffer) return known(x, y);
  return known(x, y) && known(x - 1, y) && known(x + 1, y) && known(x, y - 1) && known(x, y + 1);
}

void ImageAssembler::ShadeRun(int y, int x0, int x1) {
  const size_t at = static_cast<size_t>(y) * settings_.width + x0;
  const size_t n = static_cast<size_t>(x1 - x0);
  if (settings_.shading == Shading::kZBuffer) {
    const auto px = ShadeZBuffer(whole_, {x0, y, x1 - x0, 1}, geometry_, settings_.light);
    std::memcpy(&shaded_rgba_[at * 4], px.data(), n * 4);
  } else {
    std::memcpy(&shaded_rgba_[at * 4], &whole_.rgba[at * 4], n * 4);
  }
  CompositeInto(&shaded_rgba_[at * 4], n, settings_.background, &final_rgba_[at * 4]);
  std::fill_n(&shaded_[at], n, 1);
  shaded_count_ += n;
}

void ImageAssembler::Add(const xdr::CellResult& c) {
  const int w = settings_.width;
  for (int y = 0; y < c.h; ++y) {
    const size_t dst = static_cast<size_t>(c.y + y) * w + c.x;
    std::memcpy(&whole_.rgba[dst * 4], &c.rgba[static_cast<size_t>(y) * c.w * 4], static_cast<size_t>(c.w) * 4);
    std::memcpy(&whole_.depth[dst], &c.depth[static_cast<size_t>(y) * c.w], static_cast<size_t>(c.w) * sizeof(float));
    std::fill_n(&known_[dst], c.w, 1);
  }
  stats_.rays += c.rays, stats_.samples += c.samples, stats_.skipped += c.skipped;
  stats_.terminated += c.terminated, stats_.seconds += c.seconds;
  if (settings_.shading != Shading::kZBuffer) {
    // A pixel needs only itself: the cell's pixels are final now, its neighbours unchanged.
    for (int y = 0; y < c.h; ++y) {
      const size_t row = static_cast<size_t>(c.y + y) * w;
      for (int x = c.x, end = c.x + c.w; x < end;) {
        while (x < end && shaded_[row + x]) ++x;
        int run_end = x;
        while (run_end < end && !shaded_[row + run_end]) ++run_end;
        if (run_end > x) ShadeRun(c.y + y, x, run_end);
        x = run_end;
      }
    }
    return;
  }
  // Candidates: the cell and the one-pixel ring around it (neighbours waiting for this cell).
  const int x0 = std::max(0, c.x - 1), x1 = std::min(w, c.x + c.w + 1);
  const int y0 = std::max(0, c.y - 1), y1 = std::min(settings_.height, c.y + c.h + 1);
  for (int y = y0; y < y1; ++y) {
    int run = -1;
    for (int x = x0; x <= x1; ++x) {
      const bool go = x < x1 && !shaded_[static_cast<size_t>(y) * w + x] && Ready(x, y);
      if (go && run < 0) run = x;
      if (!go && run >= 0) {
        ShadeRun(y, run, x);
        run = -1;
      }
    }
  }
}

RenderedImage ImageAssembler::Finish() {
  RenderedImage out;
  out.width = settings_.width;
  out.height = settings_.height;
  out.stats = stats_;
  out.rgba = std::move(final_rgba_);
  out.depth = std::move(whole_.depth);
  return out;
}

RenderedImage AssembleImage(const std::vector<xdr::CellResult>& cells, const RenderSettings& s,
                            const ViewGeometry& geo) {
  std::vector<Rect> rects;
  for (const auto& c : cells) rects.push_back({c.x, c.y, c.w, c.h});
  ImageAssembler a(s, geo, rects);
  for (const auto& c : cells) a.Add(c);
  return a.Finish();
}

}  // namespace shastra
