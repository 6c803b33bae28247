// PNG files through libpng's simplified API (png_image_*), which does its own error handling
// without setjmp in our code.
#include <png.h>

#include <algorithm>
#include <cctype>
#include <cstring>

#include "xs/xs.h"

namespace shastra::xs {

Status CheckPngPath(const std::string& path) {
  const size_t dot = path.rfind('.'), slash = path.rfind('/');
  if (dot == std::string::npos || (slash != std::string::npos && dot < slash)) return Status::Ok();
  std::string ext = path.substr(dot + 1);
  for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  static const char* kOthers[] = {"jpg", "jpeg", "tif", "tiff", "bmp", "gif", "webp", "ppm", "pgm"};
  for (const char* o : kOthers) {
    if (ext == o) {
      return InvalidArgument(path + ": SHASTRA writes PNG images; name the file " + path.substr(0, dot) +
                             ".png (and convert it afterwards if another format is needed)");
    }
  }
  return Status::Ok();
}

Status WritePng(const Canvas& canvas, const std::string& path, bool alpha) {
  SHASTRA_RETURN_IF_ERROR(CheckPngPath(path));
  if (canvas.width <= 0 || canvas.height <= 0) {
    return InvalidArgument(path + ": cannot write an empty image");
  }
  png_image image;
  std::memset(&image, 0, sizeof image);
  image.version = PNG_IMAGE_VERSION;
  image.width = static_cast<png_uint_32>(canvas.width);
  image.height = static_cast<png_uint_32>(canvas.height);
  std::vector<uint8_t> rgb;
  const void* buffer = canvas.rgba.data();
  if (alpha) {
    image.format = PNG_FORMAT_RGBA;
  } else {
    image.format = PNG_FORMAT_RGB;
    rgb.resize(static_cast<size_t>(canvas.width) * canvas.height * 3);
    for (size_t i = 0, n = rgb.size() / 3; i < n; ++i) {
      std::memcpy(&rgb[i * 3], &canvas.rgba[i * 4], 3);
    }
    buffer = rgb.data();
  }
  if (!png_image_write_to_file(&image, path.c_str(), 0, buffer, 0, nullptr)) {
    return IoError(path + ": cannot write PNG (" + image.message + "); check the directory exists and is writable");
  }
  return Status::Ok();
}

Status WritePng16(const std::vector<uint16_t>& values, int width, int height,
                  const std::string& path) {
  SHASTRA_RETURN_IF_ERROR(CheckPngPath(path));
  png_image image;
  std::memset(&image, 0, sizeof image);
  image.version = PNG_IMAGE_VERSION;
  image.width = static_cast<png_uint_32>(width);
  image.height = static_cast<png_uint_32>(height);
  image.format = PNG_FORMAT_LINEAR_Y;  // 16-bit grey; libpng writes it without gamma change
  if (!png_image_write_to_file(&image, path.c_str(), 0, values.data(), 0, nullptr)) {
    return IoError(path + ": cannot write PNG (" + image.message + ")");
  }
  return Status::Ok();
}

Result<Canvas> ReadPng(const std::string& path) {
  png_image image;
  std::memset(&image, 0, sizeof image);
  image.version = PNG_IMAGE_VERSION;
  if (!png_image_begin_read_from_file(&image, path.c_str())) {
    return Corrupt(path + ": not a readable PNG (" + image.message + ")");
  }
  image.format = PNG_FORMAT_RGBA;
  Canvas canvas(static_cast<int>(image.width), static_cast<int>(image.height));
  if (!png_image_finish_read(&image, nullptr, canvas.rgba.data(), 0, nullptr)) {
    png_image_free(&image);
    return Corrupt(path + ": PNG data is damaged (" + image.message + ")");
  }
  return canvas;
}

}  // namespace shastra::xs
