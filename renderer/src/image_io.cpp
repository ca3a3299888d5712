#include "cider/image_io.h"

#include <OpenImageIO/imageio.h>

#include <filesystem>

#include "cider/error.h"

namespace cider {

int ExrImage::channel(const std::string& name) const {
  for (size_t i = 0; i < channels.size(); ++i)
    if (channels[i] == name) return static_cast<int>(i);
  return -1;
}

void write_exr(const std::string& path, int width, int height, const std::vector<std::string>& channels,
               const std::vector<float>& pixels, bool half) {
  if (pixels.size() != size_t(width) * height * channels.size())
    throw Error(path, "pixel buffer size does not match the image size");
  namespace fs = std::filesystem;
  fs::path final_path(path);
  fs::path tmp = final_path.parent_path() / (final_path.stem().string() + ".partial.exr");
  auto out = OIIO::ImageOutput::create(tmp.string());
  if (!out) throw Error(path, "cannot create an EXR writer: " + OIIO::geterror());
  OIIO::ImageSpec spec(width, height, static_cast<int>(channels.size()),
                       half ? OIIO::TypeDesc::HALF : OIIO::TypeDesc::FLOAT);
  spec.channelnames = channels;
  spec.attribute("compression", "zip");
  if (!out->open(tmp.string(), spec)) throw Error(path, "cannot open for writing: " + out->geterror());
  if (!out->write_image(OIIO::TypeDesc::FLOAT, pixels.data()))
    throw Error(path, "write failed: " + out->geterror());
  if (!out->close()) throw Error(path, "close failed: " + out->geterror());
  std::error_code ec;
  fs::rename(tmp, final_path, ec);
  if (ec) throw Error(path, "cannot move the finished image into place: " + ec.message());
}

ExrImage read_exr(const std::string& path) {
  if (!std::filesystem::exists(path)) throw Error(path, "image file not found");
  auto in = OIIO::ImageInput::open(path);
  if (!in) throw Error(path, "cannot read image: " + OIIO::geterror());
  const OIIO::ImageSpec& spec = in->spec();
  ExrImage img;
  img.width = spec.width;
  img.height = spec.height;
  img.channels = spec.channelnames;
  img.pixels.resize(size_t(spec.width) * spec.height * spec.nchannels);
  if (!in->read_image(0, 0, 0, spec.nchannels, OIIO::TypeDesc::FLOAT, img.pixels.data()))
    throw Error(path, "cannot read pixels (truncated or corrupt file?): " + in->geterror());
  in->close();
  return img;
}

}  // namespace cider
