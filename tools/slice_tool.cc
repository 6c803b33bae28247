// `shastra slice`: a cross section of a volume to a PNG image (see man/shastra-slice.1).
#include <cstdio>

#include "tools/tools.h"
#include "volume/extract.h"
#include "xs/xs.h"

namespace shastra {

int RunSlice(int argc, char** argv) {
  ToolSpec spec = {"slice",
                   "FILE -o OUT.png [--axis x|y|z] [--index I | --plane NX,NY,NZ,D] [options]",
                   "Cut a cross section out of a volume and write it as a PNG image. The slice is\n"
                   "resampled (trilinear) onto square pixels of the smallest voxel spacing, so\n"
                   "anisotropic voxels keep their shape. Without --index the middle slice is cut;\n"
                   "--plane cuts the oblique plane NX*x + NY*y + NZ*z = D (voxel index coordinates).",
                   VolumeFlags(), 1, 1, "output"};
  spec.flags.push_back({"output", "OUT.png", "the PNG file to write (required)"});
  spec.flags.push_back({"axis", "x|y|z", "the axis the slice is perpendicular to (default z)"});
  spec.flags.push_back({"section", "axial|coronal|sagittal", "the slice across the patient's axis nearest that "
                                                                "plane (by the file's orientation or --orient), instead of --axis"});
  spec.flags.push_back({"index", "I", "which slice along --axis (default: the middle one)"});
  spec.flags.push_back({"neurological", nullptr, "the patient's right on the image's right (default: radiological, "
                                                 "on the left)"});
  spec.flags.push_back({"plane", "NX,NY,NZ,D", "an oblique plane instead of --axis/--index"});
  spec.flags.push_back({"window", "W", "width of the value window (default: the volume's range)"});
  spec.flags.push_back({"level", "L", "centre of the value window (default: the range's middle)"});
  spec.flags.push_back({"auto-window", nullptr, "window from the slice's 1st..99th percentile"});
  spec.flags.push_back({"window-preset", "NAME", "CT window in HU: brain (80/40), subdural (200/75), stroke (40/40), "
                                                 "bone (2800/600), soft (400/40) or lung (1500/-600); default for a CT "
                                                 "in HU: brain for a head, else soft"});
  spec.flags.push_back({"colormap", "MAP", "colour map: grey (default), hot, bone or cool"});
  spec.flags.push_back({"size", "WxH", "fit the slice into WxH pixels (square pixels, centred)"});
  ParsedArgs args;
  if (auto rc = ParseArgs(spec, argc, argv, &args)) return *rc;

  // Everything that needs no volume is checked first, so a typo fails at once.
  if (!args.has("output")) return UsageError("slice", "missing -o OUT.png");
  const std::string output = args.get("output");
  if (Status st = xs::CheckPngPath(output); !st.ok()) return UsageError("slice", "-o " + st.message());
  SliceSpec slice;
  std::string axis_name = args.get("axis", "z");
  if (axis_name == "x") slice.axis = 0;
  else if (axis_name == "y") slice.axis = 1;
  else if (axis_name == "z") slice.axis = 2;
  else return UsageError("slice", "--axis: " + Quote(axis_name) + " is not x, y or z");
  if (args.has("section") && args.has("axis")) return UsageError("slice", "give --section or --axis, not both");
  const std::string section = args.get("section");
  if (args.has("section") && section != "axial" && section != "coronal" && section != "sagittal") {
    return UsageError("slice", "--section: " + Quote(section) + " is not axial, coronal or sagittal");
  }
  if (args.has("plane")) {
    if (args.has("axis") || args.has("index") || args.has("section")) {
      return UsageError("slice", "--plane cuts an oblique plane; give it without --axis and --index");
    }
    auto p = ParseList("--plane", args.get("plane"), 4);
    if (!p.ok()) return Fail("slice", p.status());
    const auto& v = p.value();
    if (v[0] == 0 && v[1] == 0 && v[2] == 0) {
      return UsageError("slice", "--plane: the normal NX,NY,NZ must not be 0,0,0");
    }
    slice.oblique = true;
    slice.normal = {v[0], v[1], v[2]};
    slice.d = v[3];
  }
  long long index = -1;  // checked against the volume's size once it is read
  if (args.has("index")) {
    auto i = args.Int("index", 0, -(1LL << 62), 1LL << 62);
    if (!i.ok()) return Fail("slice", i.status());
    index = i.value();
  }
  if (args.has("window-preset") && (args.has("window") || args.has("level") || args.has("auto-window"))) {
    return UsageError("slice", "--window-preset sets the window and level; give it without --window, --level and --auto-window");
  }
  Window preset_window;
  if (args.has("window-preset") && !WindowPreset(args.get("window-preset"), 0, &preset_window)) {
    return UsageError("slice", "--window-preset " + Quote(args.get("window-preset")) + " is not " + kWindowPresets);
  }
  if (args.has("auto-window") && (args.has("window") || args.has("level"))) {
    return UsageError("slice", "--auto-window chooses the window itself; give it without --window and --level");
  }
  double window = 0, level = 0;
  if (args.has("window")) {
    auto w = args.Double("window", 0);
    if (!w.ok()) return Fail("slice", w.status());
    if (!(w.value() > 0)) return UsageError("slice", "--window: " + Quote(args.get("window")) + " must be above 0");
    window = w.value();
  }
  if (args.has("level")) {
    auto l = args.Double("level", 0);
    if (!l.ok()) return Fail("slice", l.status());
    level = l.value();
  }
  Colormap colormap = Colormap::kGrey;
  if (!ParseColormap(args.get("colormap", "grey"), &colormap)) {
    return UsageError("slice", "--colormap: " + Quote(args.get("colormap")) + " is not grey, hot, bone or cool");
  }
  if (args.has("size")) {
    auto size = ParseSize("--size", args.get("size"), 2);
    if (!size.ok()) return Fail("slice", size.status());
    if (size.value()[0] > kMaxSliceSide || size.value()[1] > kMaxSliceSide) {
      return UsageError("slice", "--size: " + Quote(args.get("size")) + " exceeds " +
                                     std::to_string(kMaxSliceSide) + " pixels per side");
    }
    slice.width = static_cast<int>(size.value()[0]);
    slice.height = static_cast<int>(size.value()[1]);
  }

  const std::string path = args.positional()[0];
  auto vol = LoadVolume(args, path);
  if (!vol.ok()) return Fail("slice", vol.status());
  const Volume& v = vol.value();
  if (args.has("section")) {
    slice.axis = SectionAxis(v.axes, section);
    axis_name = std::string(1, static_cast<char>('x' + slice.axis));
  }
  if (!slice.oblique) {
    const int64_t count = v.dims[slice.axis];
    if (args.has("index") && (index < 0 || index >= count)) {
      return UsageError("slice", "--index: " + std::to_string(index) + " is out of range; " + path + " has " +
                                     std::to_string(count) + " slices along " + axis_name + ", so 0.." +
                                     std::to_string(count - 1));
    }
    slice.index = index < 0 ? count / 2 : index;
  }
  auto image = ExtractSlice(v, slice);
  if (!image.ok()) {
    const Status& s = image.status();
    if (s.code() == Code::kInvalidArgument && slice.oblique) return UsageError("slice", "--plane: " + s.message());
    return Fail("slice", s);
  }
  // As scans are read: the patient's right on the image's left (or right, --neurological).
  const std::string plane = ToReadingConvention(v, v.axes, args.has("neurological"), &image.value());
  const SliceImage& img = image.value();

  Window win;
  std::string how = "full range";
  if (args.has("auto-window")) {
    win = PercentileWindow(img);
    how = "1st..99th percentile";
  } else if (args.has("window-preset")) {
    double lo, hi;
    ComputeRange(v, &lo, &hi);
    WindowPreset(args.get("window-preset"), lo < -200 ? 0 : 1024, &win);  // (HU, or HU + 1024 as stored)
    how = args.get("window-preset") + " window";
  } else if (std::string ct; !args.has("window") && !args.has("level") && !(ct = DefaultCtWindow(v, &win)).empty()) {
    how = ct == "brain" ? "brain window, a head CT; --window-preset picks another"
                        : "soft-tissue window, a CT; --window-preset picks another";
  } else {
    win = FullRangeWindow(v);
    if (args.has("window") || args.has("level")) how = "given";
    if (args.has("window")) win.width = window;
    if (args.has("level")) win.level = level;
  }
  const xs::Canvas canvas = ApplyWindow(img, win, colormap);
  Status written = xs::WritePng(canvas, output, /*alpha=*/false);
  if (!written.ok()) return Fail("slice", written);

  std::string what = slice.oblique ? "oblique plane" : std::string(axis_name) + " slice " + std::to_string(slice.index);
  std::printf("%s: %dx%d pixels of %g mm, %s, window %g level %g (%s), %s; %s, %s\n", output.c_str(), img.width,
              img.height, img.pixel_mm, what.c_str(), win.width, win.level, how.c_str(), ColormapName(colormap),
              (plane + (slice.oblique ? " (nearest)" : "")).c_str(),
              args.has("neurological") ? "neurological (the patient's right on the right)"
                                       : "radiological (the patient's right on the left)");
  return kExitOk;
}

}  // namespace shastra
