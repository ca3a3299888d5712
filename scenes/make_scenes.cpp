// Generates the bundled scenes (figurine.gltf, figurine_smooth.gltf, plastic.gltf, calibration_cube.gltf, ... and their .bin files)
// deterministically. The checked-in files are this program's output; the test
// `scenes_up_to_date` regenerates them and compares bytes.
//
//   cider_make_scenes OUT_DIR
#include <OpenImageIO/imageio.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <numbers>
#include <string>
#include <vector>

namespace {
using nlohmann::json;
constexpr double kPi = std::numbers::pi;

struct V3 { double x, y, z; };
V3 operator-(V3 a, V3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
V3 operator*(V3 a, double s) { return {a.x * s, a.y * s, a.z * s}; }
V3 cross(V3 a, V3 b) { return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x}; }
double dot(V3 a, V3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
V3 normalize(V3 a) { double l = std::sqrt(dot(a, a)); return {a.x / l, a.y / l, a.z / l}; }

struct MeshData {
  std::vector<float> pos, nrm, uv, tan;
  std::vector<uint32_t> idx;
  void vertex(V3 p, V3 n, double u, double v, V3 t) {
    pos.insert(pos.end(), {float(p.x), float(p.y), float(p.z)});
    nrm.insert(nrm.end(), {float(n.x), float(n.y), float(n.z)});
    uv.insert(uv.end(), {float(u), float(v)});
    tan.insert(tan.end(), {float(t.x), float(t.y), float(t.z), 1.0f});
  }
  uint32_t count() const { return uint32_t(pos.size() / 3); }
};

// Lafortune's Phong-like forward lobe (-Cx = -Cy = Cz = C) with directional albedo about
// `albedo` at normal incidence: C = (albedo (n + 2) / (2 pi))^(1/n).
json phong_like_lobe(double albedo, double n) {
  double c = std::pow(albedo * (n + 2.0) / (2.0 * kPi), 1.0 / n);
  return {{"C", {-c, -c, c}}, {"n", n}};
}

// The figurine: a twisted, grooved gourd 10 cm tall standing on the turntable (y = 0).
// Neck and grooves give concavities and self-shadowing; (u, v) is its UV atlas.
V3 figurine_point(double u, double v) {
  const double H = 0.10;
  double r0 = 0.034 * std::exp(-std::pow((v - 0.32) / 0.25, 2)) + 0.020 * std::exp(-std::pow((v - 0.78) / 0.13, 2)) + 0.008;
  double close = std::sqrt(std::max(0.0, 1.0 - std::pow(2.0 * v - 1.0, 12)));
  double groove = 1.0 + 0.14 * std::pow(std::sin(kPi * v), 2) * std::cos(2.0 * kPi * (7.0 * u + 0.8 * v));
  double r = r0 * close * groove;
  return {r * std::sin(2.0 * kPi * u), H * v, r * std::cos(2.0 * kPi * u)};
}

// A closed surface over (u, v) in [0, 1]^2, u around (periodic), v from the bottom pole
// (v = 0) to the top one: rings j = 1..nv-1 with a duplicated seam column, one pole vertex per
// u-segment; normals and tangents (along +u) by central differences of the point function.
template <class PointFn>
MeshData make_uv_surface(int nu, int nv, PointFn&& point) {
  MeshData m;
  const double h = 1e-5;
  for (int j = 1; j < nv; ++j)
    for (int i = 0; i <= nu; ++i) {
      double u = double(i) / nu, v = double(j) / nv;
      V3 pu = point(u + h, v) - point(u - h, v);
      V3 pv = point(u, v + h) - point(u, v - h);
      m.vertex(point(u, v), normalize(cross(pu, pv)), u, v, normalize(pu));
    }
  auto ring = [&](int j, int i) { return uint32_t((j - 1) * (nu + 1) + i); };
  uint32_t bottom = m.count();
  for (int i = 0; i < nu; ++i) m.vertex(point(0, 0), {0, -1, 0}, (i + 0.5) / nu, 0.0, {1, 0, 0});
  uint32_t top = m.count();
  for (int i = 0; i < nu; ++i) m.vertex(point(0, 1), {0, 1, 0}, (i + 0.5) / nu, 1.0, {1, 0, 0});
  for (int i = 0; i < nu; ++i) m.idx.insert(m.idx.end(), {bottom + i, ring(1, i + 1), ring(1, i)});
  for (int j = 1; j < nv - 1; ++j)
    for (int i = 0; i < nu; ++i) {
      uint32_t a = ring(j, i), b = ring(j, i + 1), c = ring(j + 1, i + 1), d = ring(j + 1, i);
      m.idx.insert(m.idx.end(), {a, b, c, a, c, d});
    }
  for (int i = 0; i < nu; ++i) m.idx.insert(m.idx.end(), {ring(nv - 1, i), ring(nv - 1, i + 1), top + i});
  return m;
}

// The mesh flat-shaded: every triangle its own three vertices with the face normal (as a
// scanned mesh shown without smoothing), UVs kept, tangents projected onto the face. Its
// normals are exact for the surface it describes, and jump at every edge.
MeshData flat_shaded(const MeshData& m) {
  MeshData f;
  auto at = [&](const std::vector<float>& a, uint32_t i, int k) { return V3{a[k * i], a[k * i + 1], a[k * i + 2]}; };
  for (size_t t = 0; t + 2 < m.idx.size(); t += 3) {
    const uint32_t v[3] = {m.idx[t], m.idx[t + 1], m.idx[t + 2]};
    const V3 p0 = at(m.pos, v[0], 3), p1 = at(m.pos, v[1], 3), p2 = at(m.pos, v[2], 3);
    const V3 n = normalize(cross(p1 - p0, p2 - p0));
    for (uint32_t i : v) {
      V3 tg = at(m.tan, i, 4);
      tg = normalize(tg - n * dot(tg, n));
      f.vertex(at(m.pos, i, 3), n, m.uv[2 * i], m.uv[2 * i + 1], tg);
    }
    f.idx.insert(f.idx.end(), {uint32_t(t), uint32_t(t + 1), uint32_t(t + 2)});
  }
  return f;
}

// The plastic figurine: a toy mushroom 9 cm tall, a surface of revolution closed at both
// poles (the random walk needs a closed interior). Its cap flares out to a thin rim (about
// 3 mm at 4 cm radius) where translucency shows; the stem is thick. The profile is a
// Catmull-Rom curve through (radius, height) control points, from the bottom pole to the top.
V3 mushroom_profile(double t) {
  static const double pts[][2] = {{0.0, 0.0},     {0.014, 0.0005}, {0.017, 0.004},  {0.015, 0.02},  {0.012, 0.04},
                                  {0.013, 0.052}, {0.025, 0.057},  {0.038, 0.0595}, {0.042, 0.062}, {0.040, 0.0655},
                                  {0.032, 0.072}, {0.020, 0.083},  {0.008, 0.089},  {0.0, 0.090}};
  const int n = int(std::size(pts));
  double x = t * (n - 1);
  int i = std::min(n - 2, int(std::floor(x)));
  double f = x - i;
  auto P = [&](int k, int c) { return pts[std::clamp(k, 0, n - 1)][c]; };
  double out[2];
  for (int c = 0; c < 2; ++c) {  // uniform Catmull-Rom
    double p0 = P(i - 1, c), p1 = P(i, c), p2 = P(i + 1, c), p3 = P(i + 2, c);
    out[c] = 0.5 * (2 * p1 + (-p0 + p2) * f + (2 * p0 - 5 * p1 + 4 * p2 - p3) * f * f + (-p0 + 3 * p1 - 3 * p2 + p3) * f * f * f);
  }
  return {std::max(0.0, out[0]), out[1], 0.0};
}

V3 mushroom_point(double u, double v) {
  V3 rp = mushroom_profile(v);
  return {rp.x * std::sin(2.0 * kPi * u), rp.y, rp.x * std::cos(2.0 * kPi * u)};
}

// The calibration cube: resting on the turntable, one primitive (and material) per face,
// its centre `offset_x` off the turntable axis. Off the axis, the faces a camera sees at the
// four 90-degree turns stand at four places (+-offset in depth and sideways), so even the
// lowest camera (one face per turn) and the highest (the top face only) see a target that
// spans more than one face's extent; centred, the four faces the 5-degree camera sees coincide
// in one plane and its rotation error was 0.017 against 0.0015 deg (docs/calibration.md).
std::vector<MeshData> make_cube(double side, double offset_x) {
  std::vector<MeshData> faces;
  const V3 normals[6] = {{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}, {0, 0, -1}};
  const V3 tangents[6] = {{0, 0, -1}, {0, 0, 1}, {1, 0, 0}, {1, 0, 0}, {1, 0, 0}, {-1, 0, 0}};
  const V3 c{offset_x, side / 2, 0};
  for (int f = 0; f < 6; ++f) {
    MeshData m;
    V3 n = normals[f], t = tangents[f], b = cross(n, t);
    for (int k = 0; k < 4; ++k) {
      double u = (k == 1 || k == 2) ? 1 : 0, v = (k >= 2) ? 1 : 0;
      double s = side / 2, a = 2 * u - 1, bb = 2 * v - 1;
      V3 p{c.x + s * (n.x + a * t.x + bb * b.x), c.y + s * (n.y + a * t.y + bb * b.y), c.z + s * (n.z + a * t.z + bb * b.z)};
      m.vertex(p, n, u, v, t);
    }
    m.idx = {0, 1, 2, 0, 2, 3};
    faces.push_back(m);
  }
  return faces;
}

// The figurine's glaze detail the scanned mesh misses: a tangent-space normal map of a bump
// height field over the UV atlas. The map stores n = normalize(-gx, -gy, 1) with (gx, gy)
// the field's slope along the tangent (+u) and bitangent (+v):
//   h(u, v) = a1 sin(2 pi 8 u) sin(2 pi 6 v) + a2 sin(2 pi (5 u + 4 v) + 1)
//   gx = dh/du, gy = dh/dv, with 2 pi 8 a1 = 0.10 and 2 pi 5 a2 = 0.06,
// so tilts reach about 9 degrees. Periodic in u (seamless at the UV seam); 16-bit RGB.
struct NormalImage {
  int width, height;
  std::vector<uint16_t> rgb;
};
NormalImage make_figurine_normal_map(int w, int h) {
  NormalImage img{w, h, std::vector<uint16_t>(size_t(w) * h * 3)};
  const double a1 = 0.10 / (2 * kPi * 8), a2 = 0.06 / (2 * kPi * 5);
  for (int j = 0; j < h; ++j)
    for (int i = 0; i < w; ++i) {
      double u = (i + 0.5) / w, v = (j + 0.5) / h;
      double U = 2 * kPi * 8 * u, V = 2 * kPi * 6 * v, W = 2 * kPi * (5 * u + 4 * v) + 1;
      double gx = a1 * 2 * kPi * 8 * std::cos(U) * std::sin(V) + a2 * 2 * kPi * 5 * std::cos(W);
      double gy = a1 * 2 * kPi * 6 * std::sin(U) * std::cos(V) + a2 * 2 * kPi * 4 * std::cos(W);
      V3 n = normalize({-gx, -gy, 1.0});
      const double c[3] = {n.x, n.y, n.z};
      for (int k = 0; k < 3; ++k)
        img.rgb[3 * (size_t(j) * w + i) + k] = uint16_t(std::lround((c[k] * 0.5 + 0.5) * 65535.0));
    }
  return img;
}

void write_png16(const std::filesystem::path& path, const NormalImage& img) {
  auto out = OIIO::ImageOutput::create(path.string());
  OIIO::ImageSpec spec(img.width, img.height, 3, OIIO::TypeDesc::UINT16);
  if (!out || !out->open(path.string(), spec) || !out->write_image(OIIO::TypeDesc::UINT16, img.rgb.data()) ||
      !out->close()) {
    std::fprintf(stderr, "cannot write %s\n", path.string().c_str());
    std::exit(1);
  }
}

// Writes meshes (one glTF mesh with one primitive each, one node each) and materials.
// `textures` (optional): glTF "images", "samplers" and "textures" arrays, merged as given.
void write_gltf(const std::filesystem::path& path, const std::vector<MeshData>& meshes,
                const std::vector<std::string>& names, const std::vector<int>& material_of, const json& materials,
                const std::string& description, const json& textures = json::object(), std::string bin_name = "") {
  // `bin_name`: the buffer file (default: the glTF's stem + .bin); a scene that shares another's
  // geometry names that scene's buffer (the bytes are the same).
  if (bin_name.empty()) bin_name = path.stem().string() + ".bin";
  std::vector<unsigned char> bin;
  json views = json::array(), accessors = json::array(), gmeshes = json::array(), nodes = json::array();
  auto add_view = [&](const void* data, size_t bytes, int target) {
    while (bin.size() % 4) bin.push_back(0);
    size_t off = bin.size();
    bin.insert(bin.end(), static_cast<const unsigned char*>(data), static_cast<const unsigned char*>(data) + bytes);
    views.push_back({{"buffer", 0}, {"byteOffset", off}, {"byteLength", bytes}, {"target", target}});
    return int(views.size() - 1);
  };
  for (size_t mi = 0; mi < meshes.size(); ++mi) {
    const MeshData& m = meshes[mi];
    std::vector<float> lo(3, 1e30f), hi(3, -1e30f);
    for (size_t i = 0; i < m.pos.size(); ++i) {
      lo[i % 3] = std::min(lo[i % 3], m.pos[i]);
      hi[i % 3] = std::max(hi[i % 3], m.pos[i]);
    }
    auto accessor = [&](int view, int comp, size_t count, const char* type, json extra = json::object()) {
      json a = {{"bufferView", view}, {"componentType", comp}, {"count", count}, {"type", type}};
      a.update(extra);
      accessors.push_back(a);
      return int(accessors.size() - 1);
    };
    int vp = add_view(m.pos.data(), m.pos.size() * 4, 34962);
    int ap = accessor(vp, 5126, m.count(), "VEC3", {{"min", lo}, {"max", hi}});
    int an = accessor(add_view(m.nrm.data(), m.nrm.size() * 4, 34962), 5126, m.count(), "VEC3");
    int au = accessor(add_view(m.uv.data(), m.uv.size() * 4, 34962), 5126, m.count(), "VEC2");
    int at = accessor(add_view(m.tan.data(), m.tan.size() * 4, 34962), 5126, m.count(), "VEC4");
    int ai = accessor(add_view(m.idx.data(), m.idx.size() * 4, 34963), 5125, m.idx.size(), "SCALAR");
    gmeshes.push_back({{"name", names[mi]},
                       {"primitives", {{{"attributes", {{"POSITION", ap}, {"NORMAL", an}, {"TEXCOORD_0", au}, {"TANGENT", at}}},
                                        {"indices", ai}, {"material", material_of[mi]}, {"mode", 4}}}}});
    nodes.push_back({{"name", names[mi]}, {"mesh", mi}});
  }
  json node_ids = json::array();
  for (size_t i = 0; i < nodes.size(); ++i) node_ids.push_back(i);
  json g = {{"asset", {{"version", "2.0"}, {"generator", "cider_make_scenes"}, {"extras", {{"description", description}}}}},
            {"extensionsUsed", {"CIDER_lafortune"}},
            {"scene", 0},
            {"scenes", {{{"nodes", node_ids}}}},
            {"nodes", nodes},
            {"meshes", gmeshes},
            {"materials", materials},
            {"buffers", {{{"uri", bin_name}, {"byteLength", bin.size()}}}},
            {"bufferViews", views},
            {"accessors", accessors}};
  g.update(textures);
  std::ofstream(path) << g.dump(1) << "\n";
  std::ofstream(path.parent_path() / bin_name, std::ios::binary).write(reinterpret_cast<const char*>(bin.data()), bin.size());
}

json material(const std::string& name, const json& lafortune, const std::vector<double>& base_color) {
  return {{"name", name},
          {"pbrMetallicRoughness", {{"baseColorFactor", {base_color[0], base_color[1], base_color[2], 1.0}},
                                    {"metallicFactor", 0.0}, {"roughnessFactor", 0.3}}},
          {"extensions", {{"CIDER_lafortune", lafortune}}}};
}
}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: %s OUT_DIR\n", argv[0]);
    return 2;
  }
  std::filesystem::path out(argv[1]);
  std::filesystem::create_directories(out);

  // Glazed ceramic: a celadon glaze and an iron-brown glaze blended by a uv wave field;
  // each has a broad lobe and a sharp highlight lobe (paper, section 1).
  json celadon = {{"rho_d", {0.42, 0.55, 0.45}}, {"lobes", {phong_like_lobe(0.10, 12.0), phong_like_lobe(0.25, 300.0)}}};
  json iron = {{"rho_d", {0.35, 0.20, 0.10}}, {"lobes", {phong_like_lobe(0.08, 8.0), phong_like_lobe(0.20, 150.0)}}};
  json glaze = celadon;
  glaze["field"] = {{"type", "uv_waves"}, {"alt", iron}, {"frequency", {3.0, 2.0}}, {"phase", {0.0, 0.1}}, {"sharpness", 0.35}};
  json glaze_material = material("glaze", glaze, {0.42, 0.55, 0.45});
  glaze_material["normalTexture"] = {{"index", 0}, {"texCoord", 0}, {"scale", 1.0}};
  write_png16(out / "figurine_normal.png", make_figurine_normal_map(512, 384));
  json figurine_textures = {{"images", {{{"uri", "figurine_normal.png"}, {"name", "glaze bumps"}}}},
                            {"samplers", {{{"wrapS", 10497}, {"wrapT", 33071}}}},  // REPEAT in u, CLAMP in v
                            {"textures", {{{"source", 0}, {"sampler", 0}}}}};
  write_gltf(out / "figurine.gltf", {make_uv_surface(128, 96, figurine_point)}, {"figurine"}, {0}, json::array({glaze_material}),
             "Glazed-ceramic figurine: twisted grooved gourd, 10 cm, Lambert + 2 Lafortune lobes varying over uv, "
             "bump detail in a normal map (up to ~9 degrees) that the mesh does not have",
             figurine_textures);
  // The same figurine without its normal map (a smooth glaze, the mesh's normals exact): the
  // scene under which per-texel recovery, not the unmodelled bump detail, limits the error.
  json smooth_material = material("glaze", glaze, {0.42, 0.55, 0.45});
  write_gltf(out / "figurine_smooth.gltf", {make_uv_surface(128, 96, figurine_point)}, {"figurine"}, {0},
             json::array({smooth_material}),
             "Glazed-ceramic figurine without its normal map: the geometry and glaze of figurine.gltf, smooth "
             "(the mesh normals are the true ones)",
             json::object(), "figurine.bin");

  // The figurine faceted: a coarser mesh (48 x 32), flat-shaded, the smooth glaze. The mesh
  // normals are the true ones, as on a flat-shaded scan, so co-estimating normals can only
  // overfit (the case model selection must not lose on).
  write_gltf(out / "figurine_flat.gltf", {flat_shaded(make_uv_surface(48, 32, figurine_point))}, {"figurine"}, {0},
             json::array({smooth_material}),
             "Glazed-ceramic figurine, faceted: the figurine's shape on a 48 x 32 mesh, flat-shaded (face normals, "
             "exact), the smooth glaze of figurine_smooth.gltf");

  // The same smooth figurine glazed in the microfacet family (glTF's pbrMetallicRoughness:
  // Lambert + GGX with Schlick's Fresnel), the two glazes blended by the same field: the
  // capture a Lafortune fit meets in the model-mismatch study (scenes/sweeps/model_mismatch.json).
  json microfacet_glaze = {
      {"name", "glaze"},
      {"pbrMetallicRoughness", {{"baseColorFactor", {0.42, 0.55, 0.45, 1.0}}, {"metallicFactor", 0.0}, {"roughnessFactor", 0.3}}},
      {"extensions",
       {{"CIDER_microfacet",
         {{"field", {{"type", "uv_waves"},
                     {"alt", {{"baseColorFactor", {0.35, 0.20, 0.10}}, {"metallicFactor", 0.2}, {"roughnessFactor", 0.45}}},
                     {"frequency", {3.0, 2.0}}, {"phase", {0.0, 0.1}}, {"sharpness", 0.35}}}}}}}};
  write_gltf(out / "figurine_microfacet.gltf", {make_uv_surface(128, 96, figurine_point)}, {"figurine"}, {0},
             json::array({microfacet_glaze}),
             "Figurine of figurine_smooth.gltf glazed in the microfacet family (CIDER_microfacet: Lambert + GGX, "
             "Schlick Fresnel), a dielectric celadon (roughness 0.3) blended with a slightly metallic iron-brown "
             "(roughness 0.45)",
             {{"extensionsUsed", {"CIDER_microfacet"}}}, "figurine.bin");

  // Plastic: a glossy, translucent red-orange (single-scattering albedo high in red), mean
  // free path 0.5 mm, smooth-ish interface. Outside the fitter's model, as in the paper.
  json plastic_material = {{"name", "plastic"},
                           {"pbrMetallicRoughness", {{"baseColorFactor", {0.8, 0.35, 0.15, 1.0}},
                                                     {"metallicFactor", 0.0}, {"roughnessFactor", 0.1}}},
                           {"extensions", {{"CIDER_plastic", {{"albedo", {0.995, 0.9, 0.7}},
                                                              {"mean_free_path_m", 5e-4},
                                                              {"anisotropy", 0.0},
                                                              {"ior", 1.5},
                                                              {"roughness", 0.08},
                                                              {"boundary", "refract"}}}}}};
  write_gltf(out / "plastic.gltf", {make_uv_surface(128, 96, mushroom_point)}, {"mushroom"}, {0}, json::array({plastic_material}),
             "Plastic figurine: a toy mushroom 9 cm tall with a thin cap rim, glossy interface over a "
             "subsurface-scattering interior (CIDER_plastic)",
             {{"extensionsUsed", {"CIDER_lafortune", "CIDER_plastic"}}});
  // The same with the diffusing-layer boundary (cosine entry, Lambertian exit): the cheaper
  // approximation, for comparison (docs/results.md).
  plastic_material["extensions"]["CIDER_plastic"]["boundary"] = "diffuse";
  write_gltf(out / "plastic_diffuse.gltf", {make_uv_surface(128, 96, mushroom_point)}, {"mushroom"}, {0},
             json::array({plastic_material}),
             "The plastic figurine of plastic.gltf with the diffusing-layer boundary approximation (CIDER_plastic "
             "boundary \"diffuse\")",
             {{"extensionsUsed", {"CIDER_lafortune", "CIDER_plastic"}}}, "plastic.bin");

  // Calibration cube: matte paper with a black checker inset on each face; each face has
  // its own board size so that faces (and their orientation) can be told apart.
  const int squares[6][2] = {{7, 6}, {8, 6}, {9, 6}, {7, 5}, {8, 5}, {9, 5}};
  const char* face_names[6] = {"face_px", "face_nx", "face_py", "face_ny", "face_pz", "face_nz"};
  json mats = json::array();
  std::vector<std::string> names;
  std::vector<int> mat_of;
  for (int f = 0; f < 6; ++f) {
    json m = {{"rho_d", {0.80, 0.80, 0.80}},
              {"field", {{"type", "checker"}, {"alt", {{"rho_d", {0.04, 0.04, 0.04}}}},
                         {"squares", {squares[f][0], squares[f][1]}}, {"margin", 0.08}}}};
    mats.push_back(material(std::string("checker_") + face_names[f], m, {0.8, 0.8, 0.8}));
    names.push_back(face_names[f]);
    mat_of.push_back(f);
  }
  write_gltf(out / "calibration_cube.gltf", make_cube(0.08, 0.015), names, mat_of, mats,
             "Calibration cube: 8 cm, diffuse, checker board inset on each face (sizes differ per face), "
             "its centre 1.5 cm off the turntable axis along +x");
  return 0;
}
