// Scene and rig files: the bundled scenes load and are reproducible; meshes with and
// without UVs and tangents load; every malformed input gives one clear error that names
// the file and the field.
#include <gtest/gtest.h>

#include <cstdlib>
#include <array>
#include <fstream>
#include <nlohmann/json.hpp>

#include "cider/error.h"
#include "cider/rig.h"
#include "cider/scene.h"
#include "test_util.h"

using namespace cider;
using nlohmann::json;
namespace fs = std::filesystem;

namespace {

std::string slurp(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(f), {}};
}

// A one-triangle glTF with an external .bin; `attrs` chooses the vertex attributes.
// `material` (if given) replaces the material object.
json triangle_gltf(const fs::path& dir, const std::string& name, bool uv, bool tangent, const json& material_ext,
                   const json& material = nullptr) {
  std::vector<float> data = {0, 0, 0, 1, 0, 0, 0, 1, 0};  // positions
  std::vector<float> nrm = {0, 0, 1, 0, 0, 1, 0, 0, 1}, tex = {0, 0, 1, 0, 0, 1}, tan = {1, 0, 0, 1, 1, 0, 0, 1, 1, 0, 0, 1};
  std::vector<float> all = data;
  json attributes = {{"POSITION", 0}, {"NORMAL", 1}};
  json accessors = {{{"bufferView", 0}, {"componentType", 5126}, {"count", 3}, {"type", "VEC3"}, {"min", {0, 0, 0}}, {"max", {1, 1, 0}}},
                    {{"bufferView", 1}, {"componentType", 5126}, {"count", 3}, {"type", "VEC3"}}};
  json views = {{{"buffer", 0}, {"byteOffset", 0}, {"byteLength", 36}}, {{"buffer", 0}, {"byteOffset", 36}, {"byteLength", 36}}};
  all.insert(all.end(), nrm.begin(), nrm.end());
  if (uv) {
    views.push_back({{"buffer", 0}, {"byteOffset", all.size() * 4}, {"byteLength", 24}});
    accessors.push_back({{"bufferView", views.size() - 1}, {"componentType", 5126}, {"count", 3}, {"type", "VEC2"}});
    attributes["TEXCOORD_0"] = accessors.size() - 1;
    all.insert(all.end(), tex.begin(), tex.end());
  }
  if (tangent) {
    views.push_back({{"buffer", 0}, {"byteOffset", all.size() * 4}, {"byteLength", 48}});
    accessors.push_back({{"bufferView", views.size() - 1}, {"componentType", 5126}, {"count", 3}, {"type", "VEC4"}});
    attributes["TANGENT"] = accessors.size() - 1;
    all.insert(all.end(), tan.begin(), tan.end());
  }
  std::ofstream(dir / (name + ".bin"), std::ios::binary).write(reinterpret_cast<const char*>(all.data()), all.size() * 4);
  json mat = {{"name", "m"}};
  if (!material_ext.is_null()) mat["extensions"] = {{"CIDER_lafortune", material_ext}};
  if (!material.is_null()) mat = material;
  json g = {{"asset", {{"version", "2.0"}}},
            {"scene", 0},
            {"scenes", {{{"nodes", {0}}}}},
            {"nodes", {{{"mesh", 0}}}},
            {"meshes", {{{"name", "tri"}, {"primitives", {{{"attributes", attributes}, {"material", 0}}}}}}},
            {"materials", {mat}},
            {"buffers", {{{"uri", name + ".bin"}, {"byteLength", all.size() * 4}}}},
            {"bufferViews", views},
            {"accessors", accessors}};
  std::ofstream(dir / (name + ".gltf")) << g.dump(1);
  return g;
}

json good_ext() {
  return {{"rho_d", {0.5, 0.4, 0.3}}, {"lobes", {{{"C", {-1.0, -1.0, 1.0}}, {"n", 20.0}}}}};
}

// Expects f() to throw cider::Error whose message contains every one of `parts`.
template <class F>
void expect_error(F&& f, std::initializer_list<std::string> parts) {
  try {
    f();
    ADD_FAILURE() << "expected an error mentioning " << *parts.begin();
  } catch (const Error& e) {
    std::string msg = e.what();
    if (std::getenv("CIDER_SHOW_ERRORS")) std::printf("%s\n", msg.c_str());
    for (const std::string& p : parts) EXPECT_NE(msg.find(p), std::string::npos) << "message: " << msg << "\nmissing: " << p;
  }
}


}  // namespace

TEST(SceneFiles, BundledScenesLoad) {
  auto fig = Scene::load_gltf("scenes/figurine.gltf");
  EXPECT_GT(fig->triangle_count(), 20000u);
  ASSERT_EQ(fig->materials().size(), 1u);
  const MaterialField& glaze = fig->materials()[0];
  EXPECT_EQ(glaze.type, FieldType::UvWaves);
  EXPECT_EQ(glaze.base.lobe_count, 2);  // broad lobe + sharp highlight
  EXPECT_LT(glaze.base.lobes[0].n, glaze.base.lobes[1].n);
  // Spatially varying: the diffuse colour differs across the surface.
  EXPECT_GT(glm::length(glaze.at({0.0833, 0.125}).diffuse() - glaze.at({0.25, 0.125}).diffuse()), 0.1);
  // About 10 cm tall, standing on the turntable.
  EXPECT_NEAR(fig->bounds_min().y, 0.0, 1e-6);
  EXPECT_NEAR(fig->bounds_max().y, 0.10, 1e-6);

  auto cube = Scene::load_gltf("scenes/calibration_cube.gltf");
  EXPECT_EQ(cube->meshes().size(), 6u);
  EXPECT_NEAR(cube->bounds_max().x - cube->bounds_min().x, 0.08, 1e-6);
  for (const MaterialField& m : cube->materials()) {
    EXPECT_EQ(m.type, FieldType::Checker);
    EXPECT_EQ(m.base.lobe_count, 0);  // diffuse
  }
}

TEST(SceneFiles, BundledScenesAreTheGeneratorsOutput) {
  fs::path dir = test::temp_dir("scenes");
  std::string cmd = std::string(CIDER_MAKE_SCENES) + " " + dir.string();
  ASSERT_EQ(std::system(cmd.c_str()), 0);
  for (const char* f : {"figurine.gltf", "figurine_smooth.gltf", "figurine_microfacet.gltf", "figurine_flat.gltf", "figurine_flat.bin", "figurine.bin", "figurine_normal.png", "plastic.gltf", "plastic_diffuse.gltf", "plastic.bin", "calibration_cube.gltf", "calibration_cube.bin"})
    EXPECT_EQ(slurp(dir / f), slurp(fs::path("scenes") / f)) << f << " differs: rerun cider_make_scenes scenes";
  fs::remove_all(dir);
}

// The figurine's normal map, decoded by the loader and applied in the mesh's tangent frame,
// against the height field it was generated from (make_scenes.cpp): a check of the 16-bit
// decode, the image orientation (row 0 at v = 0), the wrap and the tangent-space mapping.
TEST(SceneFiles, NormalMapPerturbsShadingNotTheMesh) {
  auto fig = Scene::load_gltf("scenes/figurine.gltf");
  ASSERT_TRUE(fig->has_normal_maps());
  const double kPi = 3.14159265358979323846;
  const double a1 = 0.10 / (2 * kPi * 8), a2 = 0.06 / (2 * kPi * 5);
  double worst = 0, max_tilt = 0;
  const Mesh& m = fig->meshes()[0];
  for (size_t prim = 7; prim < m.triangle_count(); prim += 97) {
    SurfacePoint sp = fig->surface_point(0, unsigned(prim), 0.3f, 0.3f, Vec3(0.0));
    double u = sp.uv.x, v = sp.uv.y;
    if (v < 0.01 || v > 0.99) continue;  // clamped rows at the poles
    double U = 2 * kPi * 8 * u, V = 2 * kPi * 6 * v, W = 2 * kPi * (5 * u + 4 * v) + 1;
    double gx = a1 * 2 * kPi * 8 * std::cos(U) * std::sin(V) + a2 * 2 * kPi * 5 * std::cos(W);
    double gy = a1 * 2 * kPi * 6 * std::sin(U) * std::cos(V) + a2 * 2 * kPi * 4 * std::cos(W);
    const Frame& f = sp.mesh_frame;
    Vec3 expect = glm::normalize(-gx * f.t - gy * f.b + f.n);
    double err = std::acos(std::min(1.0, glm::dot(expect, sp.shading.n))) * 180 / kPi;
    worst = std::max(worst, err);
    max_tilt = std::max(max_tilt, std::acos(std::min(1.0, glm::dot(f.n, sp.shading.n))) * 180 / kPi);
    // The mesh frame is the interpolated normal alone; the shading frame stays orthonormal.
    EXPECT_NEAR(glm::length(sp.shading.n), 1.0, 1e-12);
    EXPECT_NEAR(glm::dot(sp.shading.n, sp.shading.t), 0.0, 1e-12);
  }
  EXPECT_LT(worst, 0.05) << "degrees";
  EXPECT_GT(max_tilt, 5.0) << "the detail should be visible";
  EXPECT_LT(max_tilt, 10.0);
}

TEST(SceneFiles, MissingOrMalformedNormalMapIsAClearError) {
  fs::path dir = test::temp_dir("normal_map");
  for (const char* f : {"figurine.gltf", "figurine.bin"}) fs::copy_file(fs::path("scenes") / f, dir / f);
  // Missing image.
  try {
    Scene::load_gltf((dir / "figurine.gltf").string());
    FAIL() << "missing normal map accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("figurine.gltf"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("normal map image file not found: "), std::string::npos) << e.what();
  }
  // Not an image: the message names the scene and the image.
  std::ofstream(dir / "figurine_normal.png") << "not a png";
  try {
    Scene::load_gltf((dir / "figurine.gltf").string());
    FAIL() << "undecodable normal map accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("figurine.gltf"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("image"), std::string::npos) << e.what();
    EXPECT_EQ(std::string(e.what()).find("-1 channels"), std::string::npos) << e.what();
  }
}

TEST(SceneFiles, MeshesWithAndWithoutUvAndTangentsLoad) {
  fs::path dir = test::temp_dir("attrs");
  for (int variant = 0; variant < 3; ++variant) {
    bool uv = variant >= 1, tan = variant == 2;
    const std::string name = std::array<const char*, 3>{"bare", "uv", "uv_tangent"}[variant];
    triangle_gltf(dir, name, uv, tan, good_ext());
    auto s = Scene::load_gltf((dir / (name + ".gltf")).string());
    ASSERT_EQ(s->meshes().size(), 1u);
    EXPECT_EQ(s->meshes()[0].uvs.empty(), !uv);
    EXPECT_EQ(s->meshes()[0].tangents.empty(), !tan);
    SurfacePoint sp = s->surface_point(0, 0, 0.25f, 0.25f, {0, 0, -1});
    EXPECT_NEAR(glm::length(sp.shading.t), 1.0, 1e-12);
    EXPECT_NEAR(glm::dot(sp.shading.t, sp.shading.n), 0.0, 1e-12);
    EXPECT_NEAR(sp.shading.n.z, 1.0, 1e-12);
    if (uv) {
      EXPECT_NEAR(sp.shading.t.x, 1.0, 1e-9);  // tangent follows +u (or TANGENT)
    }
  }
  // A material without our extension is Lambertian with the base colour.
  triangle_gltf(dir, "plain", false, false, nullptr);
  auto s = Scene::load_gltf((dir / "plain.gltf").string());
  EXPECT_EQ(s->materials()[0].base.lobe_count, 0);
}

// A standard pbrMetallicRoughness material marked CIDER_microfacet is the microfacet family
// (glTF's mapping: rho_d = b (1 - m), F0 = 0.04 (1 - m) + b m, alpha = r^2), with a field
// whose alt holds the same factors; what it cannot use is refused by name.
TEST(SceneFiles, MicrofacetMaterialFromMetallicRoughness) {
  const fs::path dir = test::temp_dir("microfacet_gltf");
  const json pbr = {{"baseColorFactor", {0.8, 0.5, 0.2, 1.0}}, {"metallicFactor", 0.25}, {"roughnessFactor", 0.5}};
  auto material = [&](const json& ext, const json& factors) {
    return json{{"name", "m"}, {"pbrMetallicRoughness", factors}, {"extensions", {{"CIDER_microfacet", ext}}}};
  };
  triangle_gltf(dir, "plain", true, false, nullptr, material(json::object(), pbr));
  auto s = Scene::load_gltf((dir / "plain.gltf").string());
  const Reflectance r = s->materials()[0].at({0.3, 0.3});
  ASSERT_EQ(r.family, Family::Microfacet);
  EXPECT_NEAR(r.microfacet.rho_d.x, 0.8 * 0.75, 1e-15);
  EXPECT_NEAR(r.microfacet.rho_d.z, 0.2 * 0.75, 1e-15);
  EXPECT_NEAR(r.microfacet.f0.y, 0.04 * 0.75 + 0.5 * 0.25, 1e-15);
  EXPECT_NEAR(r.microfacet.alpha, 0.25, 1e-15);
  EXPECT_STREQ(s->materials()[0].extension(), "CIDER_microfacet");

  const json alt = {{"baseColorFactor", {0.1, 0.2, 0.3}}, {"metallicFactor", 1.0}, {"roughnessFactor", 0.2}};
  const json field = {{"field", {{"type", "checker"}, {"squares", {2, 2}}, {"alt", alt}}}};
  triangle_gltf(dir, "field", true, false, nullptr, material(field, pbr));
  auto f = Scene::load_gltf((dir / "field.gltf").string());
  const Reflectance square00 = f->materials()[0].at({0.1, 0.1}), square10 = f->materials()[0].at({0.7, 0.1});
  EXPECT_NEAR(square00.microfacet.alpha, 0.04, 1e-15);  // square (0, 0) is the alt: a metal
  EXPECT_EQ(square00.microfacet.rho_d, Vec3(0.0));
  EXPECT_NEAR(square00.microfacet.f0.z, 0.3, 1e-15);
  EXPECT_NEAR(square10.microfacet.alpha, 0.25, 1e-15);
  EXPECT_EQ(f->materials()[0].to_json()["field"]["alt"]["alpha"].get<double>(), square00.microfacet.alpha);

  json mirror = pbr;
  mirror["roughnessFactor"] = 0.0;
  triangle_gltf(dir, "mirror", false, false, nullptr, material(json::object(), mirror));
  expect_error([&] { Scene::load_gltf((dir / "mirror.gltf").string()); }, {"mirror.gltf", "CIDER_microfacet", "alpha"});
  json both = material(json::object(), pbr);
  both["extensions"]["CIDER_lafortune"] = good_ext();
  triangle_gltf(dir, "both", false, false, nullptr, both);
  expect_error([&] { Scene::load_gltf((dir / "both.gltf").string()); }, {"both.gltf", "more than one", "choose one"});
  json textured = pbr;
  textured["baseColorTexture"] = {{"index", 0}};
  triangle_gltf(dir, "textured", false, false, nullptr, material(json::object(), textured));
  expect_error([&] { Scene::load_gltf((dir / "textured.gltf").string()); }, {"textured.gltf", "baseColorTexture"});
  triangle_gltf(dir, "unknown", false, false, nullptr, material({{"rho_d", {0.1, 0.1, 0.1}}}, pbr));
  expect_error([&] { Scene::load_gltf((dir / "unknown.gltf").string()); }, {"unknown.gltf", "CIDER_microfacet", "rho_d"});
  json half = alt;
  half.erase("metallicFactor");
  triangle_gltf(dir, "half", false, false, nullptr,
                material({{"field", {{"type", "checker"}, {"squares", {2, 2}}, {"alt", half}}}}, pbr));
  expect_error([&] { Scene::load_gltf((dir / "half.gltf").string()); }, {"half.gltf", "alt", "metallicFactor"});
}

TEST(SceneFiles, MalformedSceneFilesNameFileAndField) {
  fs::path dir = test::temp_dir("badscene");
  std::string missing = (dir / "nope.gltf").string();
  expect_error([&] { Scene::load_gltf(missing); }, {missing, "not found"});

  std::ofstream(dir / "broken.gltf") << "{ \"asset\": { \"version\": \"2.0\" ";
  expect_error([&] { Scene::load_gltf((dir / "broken.gltf").string()); }, {"broken.gltf", "cannot read glTF"});

  std::ofstream(dir / "empty.gltf") << R"({"asset": {"version": "2.0"}, "scenes": [{"nodes": []}], "scene": 0})";
  expect_error([&] { Scene::load_gltf((dir / "empty.gltf").string()); }, {"empty.gltf", "no mesh"});

  triangle_gltf(dir, "nobin", true, false, good_ext());
  fs::remove(dir / "nobin.bin");
  expect_error([&] { Scene::load_gltf((dir / "nobin.gltf").string()); }, {"nobin.gltf", "nobin.bin"});

  triangle_gltf(dir, "short", true, false, good_ext());
  fs::resize_file(dir / "short.bin", 40);
  expect_error([&] { Scene::load_gltf((dir / "short.gltf").string()); }, {"short.gltf"});

  json ext = good_ext();
  ext["rho_dd"] = 1;
  triangle_gltf(dir, "unknown", false, false, ext);
  expect_error([&] { Scene::load_gltf((dir / "unknown.gltf").string()); }, {"unknown.gltf", "CIDER_lafortune", "rho_dd"});

  ext = good_ext();
  ext["rho_d"] = {1.5, 0.2, 0.2};
  triangle_gltf(dir, "range", false, false, ext);
  expect_error([&] { Scene::load_gltf((dir / "range.gltf").string()); }, {"range.gltf", "rho_d[0]", "outside [0, 1]"});

  ext = good_ext();
  ext["lobes"][0]["n"] = -3;
  triangle_gltf(dir, "neg_n", false, false, ext);
  expect_error([&] { Scene::load_gltf((dir / "neg_n.gltf").string()); }, {"neg_n.gltf", "lobe 0", "exponent n"});

  ext = good_ext();
  ext["field"] = {{"type", "uv_waves"}, {"alt", {{"rho_d", {0.1, 0.1, 0.1}}}}, {"frequency", {1, 1}}};
  triangle_gltf(dir, "mismatch", false, false, ext);
  expect_error([&] { Scene::load_gltf((dir / "mismatch.gltf").string()); }, {"mismatch.gltf", "alt", "lobes"});

  ext = good_ext();
  ext["field"] = {{"type", "perlin"}, {"alt", good_ext()}};
  triangle_gltf(dir, "ftype", false, false, ext);
  expect_error([&] { Scene::load_gltf((dir / "ftype.gltf").string()); }, {"ftype.gltf", "perlin"});

  // An extension the asset requires and cider does not implement: refused (glTF 2.0, 3.12).
  triangle_gltf(dir, "required", false, false, good_ext());
  json g = json::parse(std::ifstream(dir / "required.gltf"));
  g["extensionsUsed"] = {"CIDER_lafortune", "KHR_texture_transform"};
  g["extensionsRequired"] = {"KHR_texture_transform"};
  std::ofstream(dir / "required.gltf") << g.dump();
  expect_error([&] { Scene::load_gltf((dir / "required.gltf").string()); },
               {"required.gltf", "requires the glTF extension \"KHR_texture_transform\""});
}

TEST(SceneFiles, DefaultRigResemblesThePapers) {
  Rig rig = Rig::load("scenes/rig_default.json");
  EXPECT_EQ(rig.camera_elevations.size(), 6u);
  EXPECT_EQ(rig.lamp_elevations.size(), 11u);
  EXPECT_EQ(rig.turntable_angles.size(), 4u);
  EXPECT_NEAR(rig.turntable_angles[1] - rig.turntable_angles[0], test::kPi / 2, 1e-12);
  EXPECT_EQ(rig.capture_count(), 4 * 6 * 4 * 11);
  EXPECT_TRUE(rig.is_held_out({3, 2, 0, 0}));
  EXPECT_FALSE(rig.is_held_out({0, 2, 0, 0}));
  EXPECT_EQ(rig.calibration_scene, "calibration_cube.gltf");
  // The rig written into a manifest reads back to the same rig.
  Rig again = Rig::from_json(rig.to_json(), "roundtrip");
  EXPECT_EQ(again.to_json(), rig.to_json());
}

TEST(SceneFiles, MalformedRigFilesNameFileAndField) {
  fs::path dir = test::temp_dir("badrig");
  auto write = [&](const std::string& name, const std::string& text) {
    std::ofstream(dir / name) << text;
    return (dir / name).string();
  };
  std::string p = write("syntax.json", "{ \"turntable\": [ }");
  expect_error([&] { Rig::load(p); }, {"syntax.json", "malformed JSON"});
  expect_error([&] { Rig::load((dir / "absent.json").string()); }, {"absent.json", "not found"});

  auto with = [&](const std::string& name, auto edit) {
    json j = test::default_rig_json();
    edit(j);
    return write(name, j.dump());
  };
  p = with("nocams.json", [](json& j) { j.erase("cameras"); });
  expect_error([&] { Rig::load(p); }, {"nocams.json", "missing field \"cameras\""});
  p = with("spp.json", [](json& j) { j["render"]["spp"] = 0; });
  expect_error([&] { Rig::load(p); }, {"spp.json", "render.spp"});
  p = with("typo.json", [](json& j) { j["cameras"]["elevation_deg"] = {1}; });
  expect_error([&] { Rig::load(p); }, {"typo.json", "unknown field \"cameras.elevation_deg\""});
  p = with("inten.json", [](json& j) { j["lamps"]["intensity_W_per_sr"] = {1, 2, 3}; });
  expect_error([&] { Rig::load(p); }, {"inten.json", "intensity_W_per_sr", "11 lamps"});
  p = with("elev.json", [](json& j) { j["cameras"]["elevations_deg"][2] = 120; });
  expect_error([&] { Rig::load(p); }, {"elev.json", "cameras.elevations_deg[2]"});
  p = with("held.json", [](json& j) { j["held_out"] = {{{"camera", 9}}}; });
  expect_error([&] { Rig::load(p); }, {"held.json", "held_out[0].camera"});
  p = with("width.json", [](json& j) { j["cameras"]["intrinsics"]["width"] = 10.5; });
  expect_error([&] { Rig::load(p); }, {"width.json", "cameras.intrinsics.width", "integer"});
}
