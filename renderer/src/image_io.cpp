#include "cider/image_io.h"

#include <OpenEXR/ImfChannelList.h>
#include <OpenEXR/ImfFrameBuffer.h>
#include <OpenEXR/ImfHeader.h>
#include <OpenEXR/ImfOutputFile.h>
#include <OpenEXR/ImfStdIO.h>
#include <OpenImageIO/filesystem.h>
#include <OpenImageIO/imageio.h>
#include <half.h>

#include <filesystem>
#include <sstream>

#include "cider/error.h"

namespace cider {

int ExrImage::channel(const std::string& name) const {
  for (size_t i = 0; i < channels.size(); ++i)
    if (channels[i] == name) return static_cast<int>(i);
  return -1;
}

namespace {
void move_into_place(const std::filesystem::path& tmp, const std::string& path) {
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) throw Error(path, "cannot move the finished image into place: " + ec.message());
}
}  // namespace

ExrCompression parse_exr_compression(const std::string& name, const std::string& source) {
  if (name == "none") return ExrCompression::None;
  if (name == "rle") return ExrCompression::Rle;
  if (name == "zip") return ExrCompression::Zip;
  if (name == "piz") return ExrCompression::Piz;
  throw Error(source, "unknown EXR compression \"" + name + "\" (expected none, rle, zip or piz)");
}

const char* to_string(ExrCompression c) {
  switch (c) {
    case ExrCompression::None: return "none";
    case ExrCompression::Rle: return "rle";
    case ExrCompression::Zip: return "zip";
    case ExrCompression::Piz: return "piz";
  }
  return "?";
}

FileRecord write_exr(const std::string& path, int width, int height, const std::vector<std::string>& channels,
                     const std::vector<float>& pixels, bool half, ExrCompression compression) {
  const size_t nc = channels.size();
  if (pixels.size() != size_t(width) * height * nc) throw Error(path, "pixel buffer size does not match the image size");
  try {
    Imf::Header header(width, height);
    header.compression() = compression == ExrCompression::None  ? Imf::NO_COMPRESSION
                           : compression == ExrCompression::Rle ? Imf::RLE_COMPRESSION
                           : compression == ExrCompression::Zip ? Imf::ZIP_COMPRESSION
                                                                : Imf::PIZ_COMPRESSION;
    Imf::PixelType type = half ? Imf::HALF : Imf::FLOAT;
    for (const std::string& c : channels) header.channels().insert(c, Imf::Channel(type));
    std::vector<::half> halves;
    if (half) halves.assign(pixels.begin(), pixels.end());
    Imf::StdOSStream stream;
    {
      Imf::OutputFile file(stream, header);
      Imf::FrameBuffer fb;
      for (size_t c = 0; c < nc; ++c) {
        char* base = half ? reinterpret_cast<char*>(halves.data() + c) : reinterpret_cast<char*>(const_cast<float*>(pixels.data() + c));
        size_t elem = half ? sizeof(::half) : sizeof(float);
        fb.insert(channels[c], Imf::Slice(type, base, elem * nc, elem * nc * width));
      }
      file.setFrameBuffer(fb);
      file.writePixels(height);
    }  // the destructor writes the line-offset table
    return write_file_atomic(path, stream.str());
  } catch (const Error&) {
    throw;
  } catch (const std::exception& e) {
    throw Error(path, std::string("cannot write EXR: ") + e.what());
  }
}

void write_exr_oiio(const std::string& path, int width, int height, const std::vector<std::string>& channels,
                    const std::vector<float>& pixels) {
  if (pixels.size() != size_t(width) * height * channels.size())
    throw Error(path, "pixel buffer size does not match the image size");
  bool half = false;
  namespace fs = std::filesystem;
  fs::path final_path(path);
  fs::path tmp = partial_path(final_path);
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
  move_into_place(tmp, path);
}

namespace {
// Decodes an EXR from `proxy` (the file itself when null).
ExrImage decode_exr(const std::string& path, OIIO::Filesystem::IOProxy* proxy) {
  auto in = OIIO::ImageInput::open(path, nullptr, proxy);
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
}  // namespace

ExrImage read_exr(const std::string& path) {
  if (!std::filesystem::exists(path)) throw Error(path, "image file not found");
  return decode_exr(path, nullptr);
}

namespace {
// The bytes of a recorded file, hashed as they are read; refused unless they are the recorded ones.
std::string recorded_bytes(const std::string& path, const FileRecord& recorded, const std::string& record_file) {
  if (!std::filesystem::exists(path)) throw Error(path, "image file not found (" + record_file + " lists it)");
  std::string bytes = read_file(path);
  if (const std::string problem = bytes_problem(bytes, recorded); !problem.empty())
    throw Error(path, problem + " (its record: " + record_file + "): the file was changed or damaged after it was written "
                                "(cider render --resume renders its view again)");
  return bytes;
}
}  // namespace

ExrImage read_exr(const std::string& path, const FileRecord& recorded, const std::string& record_file) {
  const std::string bytes = recorded_bytes(path, recorded, record_file);
  OIIO::Filesystem::IOMemReader memory(bytes.data(), bytes.size());
  return decode_exr(path, &memory);
}

FileRecord write_png_codes(const std::string& path, int width, int height, const std::vector<uint16_t>& codes, int bits) {
  if (codes.size() != size_t(width) * height * 3) throw Error(path, "code buffer size does not match the image size");
  std::vector<unsigned char> encoded;
  OIIO::Filesystem::IOVecOutput proxy(encoded);
  auto out = OIIO::ImageOutput::create(path, &proxy);
  if (!out) throw Error(path, "cannot create a PNG writer: " + OIIO::geterror());
  const bool eight = bits <= 8;
  OIIO::ImageSpec spec(width, height, 3, eight ? OIIO::TypeDesc::UINT8 : OIIO::TypeDesc::UINT16);
  spec.attribute("png:compressionLevel", 1);  // brackets are many: fast zlib, still lossless
  if (!out->open(path, spec)) throw Error(path, "cannot encode PNG: " + out->geterror());
  bool ok;
  if (eight) {
    std::vector<uint8_t> b(codes.begin(), codes.end());
    ok = out->write_image(OIIO::TypeDesc::UINT8, b.data());
  } else {
    ok = out->write_image(OIIO::TypeDesc::UINT16, codes.data());
  }
  if (!ok || !out->close()) throw Error(path, "PNG encoding failed: " + out->geterror());
  return write_file_atomic(path, std::string_view(reinterpret_cast<const char*>(encoded.data()), encoded.size()));
}

namespace {
std::vector<uint16_t> decode_png_codes(const std::string& path, OIIO::Filesystem::IOProxy* proxy, int& width, int& height) {
  auto in = OIIO::ImageInput::open(path, nullptr, proxy);
  if (!in) throw Error(path, "cannot read image: " + OIIO::geterror());
  const OIIO::ImageSpec& spec = in->spec();
  if (spec.nchannels != 3) throw Error(path, "expected an RGB image, found " + std::to_string(spec.nchannels) + " channels");
  width = spec.width;
  height = spec.height;
  std::vector<uint16_t> codes(size_t(width) * height * 3);
  const bool eight = spec.format == OIIO::TypeDesc::UINT8;
  bool ok;
  if (eight) {
    std::vector<uint8_t> b(codes.size());
    ok = in->read_image(0, 0, 0, 3, OIIO::TypeDesc::UINT8, b.data());
    std::copy(b.begin(), b.end(), codes.begin());
  } else {
    ok = in->read_image(0, 0, 0, 3, OIIO::TypeDesc::UINT16, codes.data());
  }
  if (!ok) throw Error(path, "cannot read pixels (truncated or corrupt file?): " + in->geterror());
  in->close();
  return codes;
}
}  // namespace

std::vector<uint16_t> read_png_codes(const std::string& path, int& width, int& height) {
  if (!std::filesystem::exists(path)) throw Error(path, "image file not found");
  return decode_png_codes(path, nullptr, width, height);
}

std::vector<uint16_t> read_png_codes(const std::string& path, const FileRecord& recorded, const std::string& record_file,
                                     int& width, int& height) {
  const std::string bytes = recorded_bytes(path, recorded, record_file);
  OIIO::Filesystem::IOMemReader memory(bytes.data(), bytes.size());
  return decode_png_codes(path, &memory, width, height);
}

}  // namespace cider
