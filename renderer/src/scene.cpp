#include "cider/scene.h"

#include <tiny_gltf.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <glm/gtc/matrix_transform.hpp>
#include <glm/gtc/quaternion.hpp>
#include <glm/gtc/type_ptr.hpp>
#include <nlohmann/json.hpp>

#include "cider/error.h"
#include "embree_ray.h"

namespace cider {
namespace {

constexpr const char* kExtension = "CIDER_lafortune";
constexpr const char* kPlasticExtension = "CIDER_plastic";
constexpr const char* kMicrofacetExtension = "CIDER_microfacet";

nlohmann::json to_json(const tinygltf::Value& v) {
  using nlohmann::json;
  if (v.IsBool()) return v.Get<bool>();
  if (v.IsInt()) return v.Get<int>();
  if (v.IsNumber()) return v.GetNumberAsDouble();
  if (v.IsString()) return v.Get<std::string>();
  if (v.IsArray()) {
    json a = json::array();
    for (size_t i = 0; i < v.ArrayLen(); ++i) a.push_back(to_json(v.Get(static_cast<int>(i))));
    return a;
  }
  if (v.IsObject()) {
    json o = json::object();
    for (const auto& key : v.Keys()) o[key] = to_json(v.Get(key));
    return o;
  }
  return nullptr;
}

// Reads accessor `index` as `comps` floats per element (normalised integers are mapped to
// [0, 1] as glTF specifies for TEXCOORD).
std::vector<float> read_floats(const tinygltf::Model& m, int index, int comps, const std::string& where) {
  if (index < 0 || index >= static_cast<int>(m.accessors.size()))
    throw Error(where, "accessor index " + std::to_string(index) + " out of range");
  const tinygltf::Accessor& a = m.accessors[index];
  if (tinygltf::GetNumComponentsInType(a.type) != comps)
    throw Error(where, "accessor " + std::to_string(index) + " has " +
                           std::to_string(tinygltf::GetNumComponentsInType(a.type)) +
                           " components, expected " + std::to_string(comps));
  if (a.bufferView < 0) throw Error(where, "sparse or view-less accessors are not supported");
  const tinygltf::BufferView& bv = m.bufferViews.at(a.bufferView);
  const tinygltf::Buffer& buf = m.buffers.at(bv.buffer);
  int csize = tinygltf::GetComponentSizeInBytes(a.componentType);
  int stride = a.ByteStride(bv);
  if (csize <= 0 || stride <= 0) throw Error(where, "accessor " + std::to_string(index) + " has an invalid layout");
  size_t begin = bv.byteOffset + a.byteOffset;
  if (a.count > 0 && begin + (a.count - 1) * stride + comps * csize > buf.data.size())
    throw Error(where, "accessor " + std::to_string(index) + " reads past the end of its buffer (truncated file?)");
  std::vector<float> out(a.count * comps);
  for (size_t i = 0; i < a.count; ++i) {
    const unsigned char* p = buf.data.data() + begin + i * stride;
    for (int c = 0; c < comps; ++c) {
      const unsigned char* q = p + c * csize;
      float v = 0;
      switch (a.componentType) {
        case TINYGLTF_COMPONENT_TYPE_FLOAT: std::memcpy(&v, q, 4); break;
        case TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE: v = *q / 255.0f; break;
        case TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT: { uint16_t s; std::memcpy(&s, q, 2); v = s / 65535.0f; break; }
        default: throw Error(where, "accessor " + std::to_string(index) + " has an unsupported component type");
      }
      if (!std::isfinite(v)) throw Error(where, "accessor " + std::to_string(index) + " holds NaN or Inf");
      out[i * comps + c] = v;
    }
  }
  return out;
}

std::vector<uint32_t> read_indices(const tinygltf::Model& m, int index, const std::string& where) {
  const tinygltf::Accessor& a = m.accessors.at(index);
  const tinygltf::BufferView& bv = m.bufferViews.at(a.bufferView);
  const tinygltf::Buffer& buf = m.buffers.at(bv.buffer);
  int csize = tinygltf::GetComponentSizeInBytes(a.componentType);
  int stride = a.ByteStride(bv);
  size_t begin = bv.byteOffset + a.byteOffset;
  if (csize <= 0 || stride <= 0 || (a.count > 0 && begin + (a.count - 1) * stride + csize > buf.data.size()))
    throw Error(where, "index accessor " + std::to_string(index) + " is malformed or truncated");
  std::vector<uint32_t> out(a.count);
  for (size_t i = 0; i < a.count; ++i) {
    const unsigned char* p = buf.data.data() + begin + i * stride;
    switch (a.componentType) {
      case TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE: out[i] = *p; break;
      case TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT: { uint16_t s; std::memcpy(&s, p, 2); out[i] = s; break; }
      case TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT: std::memcpy(&out[i], p, 4); break;
      default: throw Error(where, "index accessor has an unsupported component type");
    }
  }
  return out;
}

glm::dmat4 node_matrix(const tinygltf::Node& n) {
  if (n.matrix.size() == 16) return glm::make_mat4(n.matrix.data());
  glm::dmat4 t(1.0), r(1.0), s(1.0);
  if (n.translation.size() == 3) t = glm::translate(glm::dmat4(1.0), glm::make_vec3(n.translation.data()));
  if (n.rotation.size() == 4)
    r = glm::mat4_cast(glm::dquat(n.rotation[3], n.rotation[0], n.rotation[1], n.rotation[2]));
  if (n.scale.size() == 3) s = glm::scale(glm::dmat4(1.0), glm::make_vec3(n.scale.data()));
  return t * r * s;
}

void add_node_meshes(const tinygltf::Model& m, int node, const glm::dmat4& parent,
                     const std::string& path, std::vector<Mesh>& out, int depth) {
  if (depth > 64) throw Error(path, "node hierarchy deeper than 64 (cycle?)");
  const tinygltf::Node& n = m.nodes.at(node);
  glm::dmat4 world = parent * node_matrix(n);
  glm::dmat3 normal_m = glm::transpose(glm::inverse(glm::dmat3(world)));
  if (n.mesh >= 0) {
    const tinygltf::Mesh& gm = m.meshes.at(n.mesh);
    for (size_t pi = 0; pi < gm.primitives.size(); ++pi) {
      const tinygltf::Primitive& prim = gm.primitives[pi];
      std::string where = path + ": mesh \"" + gm.name + "\" primitive " + std::to_string(pi);
      if (prim.mode != TINYGLTF_MODE_TRIANGLES && prim.mode != -1)
        throw Error(where, "only triangle primitives are supported (mode " + std::to_string(prim.mode) + ")");
      auto pos_it = prim.attributes.find("POSITION");
      if (pos_it == prim.attributes.end()) throw Error(where, "has no POSITION attribute");
      Mesh mesh;
      mesh.name = gm.name.empty() ? "mesh" + std::to_string(n.mesh) : gm.name;
      std::vector<float> p = read_floats(m, pos_it->second, 3, where);
      size_t nv = p.size() / 3;
      for (size_t i = 0; i < nv; ++i)
        mesh.positions.push_back(glm::vec3(world * glm::dvec4(p[3 * i], p[3 * i + 1], p[3 * i + 2], 1.0)));
      if (auto it = prim.attributes.find("NORMAL"); it != prim.attributes.end()) {
        std::vector<float> q = read_floats(m, it->second, 3, where);
        if (q.size() != p.size()) throw Error(where, "NORMAL count differs from POSITION count");
        for (size_t i = 0; i < nv; ++i) {
          glm::dvec3 v = normal_m * glm::dvec3(q[3 * i], q[3 * i + 1], q[3 * i + 2]);
          double len = glm::length(v);
          if (!(len > 0)) throw Error(where, "NORMAL " + std::to_string(i) + " has zero length");
          mesh.normals.push_back(glm::vec3(v / len));
        }
      }
      if (auto it = prim.attributes.find("TEXCOORD_0"); it != prim.attributes.end()) {
        std::vector<float> q = read_floats(m, it->second, 2, where);
        if (q.size() / 2 != nv) throw Error(where, "TEXCOORD_0 count differs from POSITION count");
        for (size_t i = 0; i < nv; ++i) mesh.uvs.push_back({q[2 * i], q[2 * i + 1]});
      }
      if (auto it = prim.attributes.find("TANGENT"); it != prim.attributes.end()) {
        std::vector<float> q = read_floats(m, it->second, 4, where);
        if (q.size() / 4 != nv) throw Error(where, "TANGENT count differs from POSITION count");
        glm::dmat3 lin(world);
        for (size_t i = 0; i < nv; ++i) {
          glm::dvec3 t = lin * glm::dvec3(q[4 * i], q[4 * i + 1], q[4 * i + 2]);
          mesh.tangents.push_back(glm::vec4(glm::vec3(t), q[4 * i + 3] < 0 ? -1.0f : 1.0f));
        }
      }
      if (prim.indices >= 0) {
        mesh.indices = read_indices(m, prim.indices, where);
      } else {
        for (size_t i = 0; i < nv; ++i) mesh.indices.push_back(static_cast<uint32_t>(i));
      }
      if (mesh.indices.size() % 3 != 0 || mesh.indices.empty())
        throw Error(where, "index count " + std::to_string(mesh.indices.size()) + " is not a positive multiple of 3");
      for (uint32_t idx : mesh.indices)
        if (idx >= nv) throw Error(where, "index " + std::to_string(idx) + " out of range (" + std::to_string(nv) + " vertices)");
      mesh.material = prim.material;  // resolved by the caller (-1 = default)
      out.push_back(std::move(mesh));
    }
  }
  for (int c : n.children) add_node_meshes(m, c, world, path, out, depth + 1);
}

// The material's glTF normalTexture, decoded to unit tangent-space vectors; null if none.
std::shared_ptr<const NormalMap> load_normal_map(const tinygltf::Model& m, const tinygltf::NormalTextureInfo& info,
                                                 const std::string& path, const std::string& where) {
  if (info.index < 0) return nullptr;
  const std::string w = where + " normalTexture";
  if (info.index >= static_cast<int>(m.textures.size())) throw Error(w, "texture index out of range");
  if (info.texCoord != 0) throw Error(w, "only TEXCOORD_0 is supported (texCoord " + std::to_string(info.texCoord) + ")");
  const tinygltf::Texture& tex = m.textures[info.index];
  if (tex.source < 0 || tex.source >= static_cast<int>(m.images.size())) throw Error(w, "texture has no valid image");
  const tinygltf::Image& img = m.images[tex.source];
  auto nm = std::make_shared<NormalMap>();
  nm->source = path + ": image \"" + (img.uri.empty() ? img.name : img.uri) + "\"";
  if (img.image.empty() && img.width <= 0) {  // tinygltf leaves an image it could not read undecoded
    const std::filesystem::path file = std::filesystem::path(path).parent_path() / img.uri;
    if (!img.uri.empty() && img.uri.rfind("data:", 0) != 0 && !std::filesystem::exists(file))
      throw Error(nm->source, "normal map image file not found: " + file.string());
    throw Error(nm->source, "normal map image could not be decoded (not a PNG or JPEG?)");
  }
  if (img.width <= 0 || img.height <= 0 || img.component < 3 || (img.bits != 8 && img.bits != 16))
    throw Error(nm->source, "normal map must be an 8- or 16-bit RGB(A) image (got " + std::to_string(img.component) +
                                " channels of " + std::to_string(img.bits) + " bits)");
  const size_t need = size_t(img.width) * img.height * img.component * (img.bits / 8);
  if (img.image.size() < need) throw Error(nm->source, "image data is truncated");
  if (!(std::isfinite(info.scale) && info.scale >= 0 && info.scale <= 100))
    throw Error(w, "scale must be in [0, 100]");
  if (tex.sampler >= 0) {
    const tinygltf::Sampler& smp = m.samplers.at(tex.sampler);
    for (int wrap : {smp.wrapS, smp.wrapT})
      if (wrap != TINYGLTF_TEXTURE_WRAP_REPEAT && wrap != TINYGLTF_TEXTURE_WRAP_CLAMP_TO_EDGE)
        throw Error(w, "sampler wrap mode " + std::to_string(wrap) + " is not supported (REPEAT or CLAMP_TO_EDGE)");
    nm->repeat_s = smp.wrapS == TINYGLTF_TEXTURE_WRAP_REPEAT;
    nm->repeat_t = smp.wrapT == TINYGLTF_TEXTURE_WRAP_REPEAT;
  }
  nm->width = img.width;
  nm->height = img.height;
  nm->scale = info.scale;
  nm->xyz.resize(size_t(img.width) * img.height * 3);
  const double max_value = img.bits == 16 ? 65535.0 : 255.0;
  for (size_t i = 0; i < size_t(img.width) * img.height; ++i) {
    double v[3];
    for (int c = 0; c < 3; ++c) {
      const size_t at = i * img.component + c;
      double q = img.bits == 16 ? double(uint16_t(img.image[2 * at] | (img.image[2 * at + 1] << 8)))
                                : double(img.image[at]);
      v[c] = 2.0 * q / max_value - 1.0;
    }
    // glTF: scaledNormal = normalize((2 c - 1) * vec3(scale, scale, 1)).
    Vec3 n(v[0] * info.scale, v[1] * info.scale, v[2]);
    double len = glm::length(n);
    if (!(len > 0) || n.z <= 0)
      throw Error(nm->source, "texel " + std::to_string(i % img.width) + ", " + std::to_string(i / img.width) +
                                  " decodes to a normal at or below the tangent plane");
    n /= len;
    for (int c = 0; c < 3; ++c) nm->xyz[3 * i + c] = float(n[c]);
  }
  return nm;
}

void embree_error(void*, RTCError code, const char* str) {
  // Embree reports through a callback; a C++ exception cannot cross it, so we log here
  // and check rtcGetDeviceError after each build step.
  (void)code;
  (void)str;
}

}  // namespace

Scene::~Scene() {
  if (scene_) rtcReleaseScene(scene_);
  if (device_) rtcReleaseDevice(device_);
}

size_t Scene::triangle_count() const {
  size_t n = 0;
  for (const Mesh& m : meshes_) n += m.triangle_count();
  return n;
}

std::unique_ptr<Scene> Scene::load_gltf(const std::string& path) {
  if (!std::filesystem::exists(path)) throw Error(path, "file not found");
  tinygltf::TinyGLTF loader;
  tinygltf::Model model;
  std::string err, warn;
  bool ok = path.size() > 4 && path.substr(path.size() - 4) == ".glb"
                ? loader.LoadBinaryFromFile(&model, &err, &warn, path)
                : loader.LoadASCIIFromFile(&model, &err, &warn, path);
  if (!ok || !err.empty()) {
    while (!err.empty() && (err.back() == '\n' || err.back() == ' ')) err.pop_back();
    throw Error(path, "cannot read glTF: " + (err.empty() ? std::string("unknown error") : err));
  }
  // The glTF specification: a loader must refuse an asset that requires an extension it does
  // not implement. cider implements its own three; texture transforms and the like it does not.
  for (const std::string& ext : model.extensionsRequired)
    if (ext != kExtension && ext != kPlasticExtension && ext != kMicrofacetExtension)
      throw Error(path, "requires the glTF extension \"" + ext +
                            "\" (extensionsRequired), which cider does not implement (it knows CIDER_lafortune, CIDER_microfacet and CIDER_plastic)");
  std::vector<Mesh> meshes;
  int scene_index = model.defaultScene >= 0 ? model.defaultScene : 0;
  if (!model.scenes.empty()) {
    for (int node : model.scenes.at(scene_index).nodes) add_node_meshes(model, node, glm::dmat4(1.0), path, meshes, 0);
  } else {
    for (size_t i = 0; i < model.nodes.size(); ++i) add_node_meshes(model, static_cast<int>(i), glm::dmat4(1.0), path, meshes, 0);
  }
  if (meshes.empty()) throw Error(path, "the scene contains no mesh");

  std::vector<MaterialField> materials;
  std::vector<std::shared_ptr<const NormalMap>> normal_maps;
  for (size_t i = 0; i < model.materials.size(); ++i) {
    const tinygltf::Material& gm = model.materials[i];
    std::string where = path + ": material \"" + gm.name + "\" (" + std::to_string(i) + ")";
    auto it = gm.extensions.find(kExtension);
    auto plastic = gm.extensions.find(kPlasticExtension);
    auto microfacet = gm.extensions.find(kMicrofacetExtension);
    const int reflectance_extensions =
        int(it != gm.extensions.end()) + int(plastic != gm.extensions.end()) + int(microfacet != gm.extensions.end());
    if (reflectance_extensions > 1)
      throw Error(where, std::string("has more than one of ") + kExtension + ", " + kMicrofacetExtension + " and " +
                             kPlasticExtension + "; choose one");
    MaterialField f;
    if (plastic != gm.extensions.end()) {
      f = MaterialField::lambert(Vec3(0.0), gm.name);
      f.plastic = PlasticMedium::from_json(to_json(plastic->second), where + " extension " + kPlasticExtension);
    } else if (it != gm.extensions.end()) {
      f = MaterialField::from_json(to_json(it->second), where + " extension " + kExtension);
    } else if (microfacet != gm.extensions.end()) {
      // The standard pbrMetallicRoughness factors, shaded as the microfacet family.
      const auto& pbr = gm.pbrMetallicRoughness;
      if (pbr.baseColorTexture.index >= 0 || pbr.metallicRoughnessTexture.index >= 0)
        throw Error(where, std::string(kMicrofacetExtension) +
                               ": baseColorTexture and metallicRoughnessTexture are not read; give the factors "
                               "(and a \"field\" for spatial variation)");
      const auto& c = pbr.baseColorFactor;
      const Microfacet base = Microfacet::from_metallic_roughness({c[0], c[1], c[2]}, pbr.metallicFactor, pbr.roughnessFactor);
      f = MaterialField::from_microfacet_json(to_json(microfacet->second), base, where + " extension " + kMicrofacetExtension);
    } else {
      // No reflectance extension: Lambertian with the glTF base colour as albedo.
      const auto& c = gm.pbrMetallicRoughness.baseColorFactor;
      f = MaterialField::lambert({c[0], c[1], c[2]}, gm.name);
      f.base.validate(where + " baseColorFactor");
    }
    f.name = gm.name;
    materials.push_back(std::move(f));
    normal_maps.push_back(load_normal_map(model, gm.normalTexture, path, where));
  }
  int default_material = -1;
  for (Mesh& m : meshes) {
    if (m.material < 0) {
      if (default_material < 0) {
        default_material = static_cast<int>(materials.size());
        materials.push_back(MaterialField::lambert(Vec3(0.8), "default"));
      }
      m.material = default_material;
    } else if (m.material >= static_cast<int>(materials.size())) {
      throw Error(path, "mesh \"" + m.name + "\" refers to material " + std::to_string(m.material) + " which does not exist");
    }
  }
  return from_meshes(std::move(meshes), std::move(materials), path, std::move(normal_maps));
}

std::unique_ptr<Scene> Scene::from_meshes(std::vector<Mesh> meshes, std::vector<MaterialField> materials,
                                          const std::string& source,
                                          std::vector<std::shared_ptr<const NormalMap>> normal_maps) {
  std::unique_ptr<Scene> s(new Scene());
  s->meshes_ = std::move(meshes);
  s->materials_ = std::move(materials);
  if (normal_maps.size() > s->materials_.size())
    throw Error(source, "more normal maps than materials");
  s->normal_maps_ = std::move(normal_maps);
  s->build(source);
  return s;
}

void Scene::build(const std::string& source) {
  source_ = source;
  for (Mesh& m : meshes_) {
    if (m.material < 0 || m.material >= static_cast<int>(materials_.size()))
      throw Error(source, "mesh \"" + m.name + "\" has no valid material");
    if (!m.normals.empty() && m.normals.size() != m.positions.size())
      throw Error(source, "mesh \"" + m.name + "\": normal count differs from position count");
    // Unit vertex normals (glTF's are already): surface_point's lift uses them as they are.
    for (size_t i = 0; i < m.normals.size(); ++i) {
      const double len = glm::length(glm::dvec3(m.normals[i]));
      if (!(len > 0) || !std::isfinite(len))
        throw Error(source, "mesh \"" + m.name + "\": normal " + std::to_string(i) + " has zero length or is not finite");
      if (std::abs(len - 1) > 1e-6) m.normals[i] = glm::vec3(glm::dvec3(m.normals[i]) / len);
    }
    for (const glm::vec3& p : m.positions)
      if (!std::isfinite(p.x) || !std::isfinite(p.y) || !std::isfinite(p.z))
        throw Error(source, "mesh \"" + m.name + "\" has a NaN or Inf vertex position");
  }
  // $CIDER_EMBREE_CONFIG goes to Embree's device (e.g. "isa=sse4.2"): it pins Embree's own CPU
  // dispatch, as $CIDER_ISA pins cider's kernels, to compare code paths on one machine.
  const char* env = std::getenv("CIDER_EMBREE_CONFIG");
  const std::string config = env ? env : "";
  device_ = rtcNewDevice(config.empty() ? nullptr : config.c_str());
  if (!device_)
    throw Error(config.empty() ? source : "CIDER_EMBREE_CONFIG=" + config,
                config.empty() ? "cannot create an Embree device" : "cannot create an Embree device with this configuration");
  rtcSetDeviceErrorFunction(device_, embree_error, nullptr);
  scene_ = rtcNewScene(device_);
  rtcSetSceneBuildQuality(scene_, RTC_BUILD_QUALITY_MEDIUM);
  // Random walks inside a plastic must not slip out between triangles: robust traversal
  // for scenes that have one (only they pay for it).
  for (const MaterialField& m : materials_)
    if (m.plastic) rtcSetSceneFlags(scene_, RTC_SCENE_FLAG_ROBUST);

  bmin_ = glm::dvec3(std::numeric_limits<double>::max());
  bmax_ = -bmin_;
  face_tangents_.resize(meshes_.size());
  for (size_t gi = 0; gi < meshes_.size(); ++gi) {
    const Mesh& m = meshes_[gi];
    RTCGeometry g = rtcNewGeometry(device_, RTC_GEOMETRY_TYPE_TRIANGLE);
    auto* v = static_cast<float*>(rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                                                          3 * sizeof(float), m.positions.size()));
    for (size_t i = 0; i < m.positions.size(); ++i) {
      v[3 * i] = m.positions[i].x;
      v[3 * i + 1] = m.positions[i].y;
      v[3 * i + 2] = m.positions[i].z;
      bmin_ = glm::min(bmin_, glm::dvec3(m.positions[i]));
      bmax_ = glm::max(bmax_, glm::dvec3(m.positions[i]));
    }
    auto* idx = static_cast<unsigned*>(rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                                                               3 * sizeof(unsigned), m.triangle_count()));
    std::copy(m.indices.begin(), m.indices.end(), idx);
    rtcCommitGeometry(g);
    unsigned id = rtcAttachGeometry(scene_, g);
    rtcReleaseGeometry(g);
    if (id != gi) throw Error(source, "unexpected Embree geometry id");

    // Without TANGENT the tangent follows dP/du (so anisotropic lobes align with the
    // texture's u axis), or an arbitrary frame when there are no UVs.
    if (m.tangents.empty() && !m.uvs.empty()) {
      auto& ft = face_tangents_[gi];
      ft.resize(m.triangle_count());
      for (size_t t = 0; t < m.triangle_count(); ++t) {
        uint32_t a = m.indices[3 * t], b = m.indices[3 * t + 1], c = m.indices[3 * t + 2];
        glm::dvec3 e1 = glm::dvec3(m.positions[b] - m.positions[a]), e2 = glm::dvec3(m.positions[c] - m.positions[a]);
        glm::dvec2 d1 = glm::dvec2(m.uvs[b] - m.uvs[a]), d2 = glm::dvec2(m.uvs[c] - m.uvs[a]);
        double det = d1.x * d2.y - d2.x * d1.y;
        ft[t] = std::abs(det) > 1e-20 ? (e1 * d2.y - e2 * d1.y) / det : glm::dvec3(0.0);
      }
    }
  }
  rtcCommitScene(scene_);
  if (rtcGetDeviceError(device_) != RTC_ERROR_NONE) throw Error(source, "Embree failed to build the scene");
  double extent = std::max({std::abs(bmin_.x), std::abs(bmin_.y), std::abs(bmin_.z), std::abs(bmax_.x),
                            std::abs(bmax_.y), std::abs(bmax_.z)});
  // Float positions carry a relative error of ~6e-8; the hit point's error grows with the
  // distance travelled too. 1e-5 of the scene extent is ~150 float ulps: safe, and far
  // below any feature of a 10 cm object (1 micrometre).
  eps_ = 1e-5 * std::max(extent, 1e-3);
}

bool Scene::occluded(const Vec3& org, const Vec3& dir, double tfar) const {
  RTCIntersectContext ctx;
  rtcInitIntersectContext(&ctx);
  RTCRay r = make_ray(org, dir, float(tfar));
  rtcOccluded1(scene_, &ctx, &r);
  return r.tfar < 0;
}

std::optional<SurfacePoint> Scene::intersect(const Vec3& org, const Vec3& dir) const {
  RTCIntersectContext ctx;
  rtcInitIntersectContext(&ctx);
  RTCRayHit rh;
  rh.ray = make_ray(org, dir, INFINITY);
  rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
  rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
  rtcIntersect1(scene_, &ctx, &rh);
  if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) return std::nullopt;
  return surface_point(rh.hit.geomID, rh.hit.primID, rh.hit.u, rh.hit.v, dir);
}

SurfacePoint Scene::surface_point(unsigned geom_id, unsigned prim_id, float bu, float bv,
                                  const Vec3& ray_dir) const {
  const Mesh& m = meshes_[geom_id];
  uint32_t ia = m.indices[3 * prim_id], ib = m.indices[3 * prim_id + 1], ic = m.indices[3 * prim_id + 2];
  double u = bu, v = bv, w = 1.0 - u - v;
  glm::dvec3 pa(m.positions[ia]), pb(m.positions[ib]), pc(m.positions[ic]);
  SurfacePoint sp;
  sp.p = w * pa + u * pb + v * pc;
  glm::dvec3 ng = glm::cross(pb - pa, pc - pa);
  double len = glm::length(ng);
  ng = len > 0 ? ng / len : glm::dvec3(0, 1, 0);
  Vec3 ns = ng;
  if (!m.normals.empty()) {
    ns = w * glm::dvec3(m.normals[ia]) + u * glm::dvec3(m.normals[ib]) + v * glm::dvec3(m.normals[ic]);
    double l = glm::length(ns);
    ns = l > 0 ? ns / l : ng;
  }
  if (!m.uvs.empty())
    sp.uv = w * glm::dvec2(m.uvs[ia]) + u * glm::dvec2(m.uvs[ib]) + v * glm::dvec2(m.uvs[ic]);
  // Two-sided: both normals face the incoming ray.
  if (glm::dot(ng, ray_dir) > 0) ng = -ng;
  const double side = glm::dot(ns, ng) < 0 ? -1.0 : 1.0;
  ns *= side;
  sp.ng = ng;
  sp.horizon = ns;
  sp.shadow_origin = sp.p;
  if (!m.normals.empty()) {
    // Hanika's lift: P' = P - sum_i b_i min(0, (P - V_i).N_i) N_i, with each vertex's tangent
    // plane correcting P only where P lies below it (a convex patch is lifted, a concave one
    // left alone).
    const glm::dvec3 pv[3] = {pa, pb, pc};
    const double bary[3] = {w, u, v};
    const uint32_t iv[3] = {ia, ib, ic};
    for (int k = 0; k < 3; ++k) {
      const glm::dvec3 nk = side * glm::dvec3(m.normals[iv[k]]);  // unit (Scene::build)
      sp.shadow_origin -= bary[k] * std::min(0.0, glm::dot(sp.p - pv[k], nk)) * nk;
    }
  }
  if (!m.tangents.empty()) {
    glm::dvec3 t = w * glm::dvec3(glm::vec3(m.tangents[ia])) + u * glm::dvec3(glm::vec3(m.tangents[ib])) +
                   v * glm::dvec3(glm::vec3(m.tangents[ic]));
    sp.shading = Frame::from_normal_tangent(ns, t, m.tangents[ia].w);
  } else if (!face_tangents_[geom_id].empty()) {
    sp.shading = Frame::from_normal_tangent(ns, face_tangents_[geom_id][prim_id]);
  } else {
    sp.shading = Frame::from_normal(ns);
  }
  sp.mesh_frame = sp.shading;
  if (const NormalMap* nm = normal_map(size_t(m.material))) {
    // Tangent space of the (possibly flipped) interpolated frame; the tangent keeps its
    // direction, so the perturbation follows the texture whichever side is seen.
    const Frame& f = sp.mesh_frame;
    Vec3 d = nm->sample(sp.uv);
    Vec3 n = glm::normalize(f.t * d.x + f.b * d.y + f.n * d.z);
    double handed = glm::dot(glm::cross(f.n, f.t), f.b) < 0 ? -1.0 : 1.0;
    sp.shading = Frame::from_normal_tangent(n, f.t, handed);
  }
  sp.surface_id = static_cast<int>(geom_id);
  sp.prim_id = static_cast<int>(prim_id);
  sp.material = &materials_[m.material];
  return sp;
}

bool Scene::has_normal_maps() const {
  for (const auto& nm : normal_maps_)
    if (nm) return true;
  return false;
}

Vec3 NormalMap::sample(const Vec2& uv) const {
  // Texel centres at ((i + 0.5) / W, (j + 0.5) / H).
  auto coord = [](double t, int size, bool repeat, int& i0, int& i1, double& f) {
    double x = t * size - 0.5;
    double fl = std::floor(x);
    f = x - fl;
    long i = long(fl);
    if (repeat) {
      i0 = int(((i % size) + size) % size);
      i1 = (i0 + 1) % size;
    } else {
      i0 = int(std::clamp<long>(i, 0, size - 1));
      i1 = int(std::clamp<long>(i + 1, 0, size - 1));
    }
  };
  int x0, x1, y0, y1;
  double fx, fy;
  coord(std::isfinite(uv.x) ? uv.x : 0.0, width, repeat_s, x0, x1, fx);
  coord(std::isfinite(uv.y) ? uv.y : 0.0, height, repeat_t, y0, y1, fy);
  auto at = [&](int x, int y) {
    const float* p = &xyz[3 * (size_t(y) * width + x)];
    return Vec3(p[0], p[1], p[2]);
  };
  Vec3 n = (1 - fy) * ((1 - fx) * at(x0, y0) + fx * at(x1, y0)) + fy * ((1 - fx) * at(x0, y1) + fx * at(x1, y1));
  double len = glm::length(n);
  return len > 0 ? n / len : Vec3(0, 0, 1);
}

}  // namespace cider
