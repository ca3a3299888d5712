#!/usr/bin/env python3
"""A Wavefront OBJ mesh as a cider scene (glTF 2.0 with the CIDER_lafortune glaze), e.g. the
Stanford bunny for the surface-patch texel path (a mesh without UVs: docs/scene-format.md).

    scripts/mesh_to_gltf.py MESH.obj OUT.gltf [--height 0.1] [--material scenes/figurine_smooth.gltf]

The mesh is scaled to the given height (m), centred on the turntable axis and set on the
turntable (y = 0, +Y up as glTF). Normals: the file's per-vertex normals when every face
names them, else area-weighted vertex normals. The material is the first material of the
--material scene without its spatial field (one uniform glaze). Writes OUT.gltf and OUT.bin.
"""
import argparse
import json
import os
import struct
import sys

import numpy as np


def read_obj(path):
    positions, normals, faces = [], [], []
    with open(path, encoding="utf-8", errors="replace") as f:
        for number, line in enumerate(f, 1):
            parts = line.split()
            if not parts:
                continue
            try:
                if parts[0] == "v":
                    positions.append([float(x) for x in parts[1:4]])
                elif parts[0] == "vn":
                    normals.append([float(x) for x in parts[1:4]])
                elif parts[0] == "f":
                    corners = []
                    for c in parts[1:]:
                        fields = c.split("/")
                        v = int(fields[0])
                        n = int(fields[2]) if len(fields) > 2 and fields[2] else 0
                        corners.append((v - 1 if v > 0 else len(positions) + v, n - 1 if n > 0 else (len(normals) + n if n < 0 else -1)))
                    for k in range(1, len(corners) - 1):  # a fan of triangles
                        faces.append((corners[0], corners[k], corners[k + 1]))
            except ValueError as e:
                sys.exit(f"{path}:{number}: cannot read this line ({e})")
    if not positions or not faces:
        sys.exit(f"{path}: no vertices or faces")
    return np.array(positions, dtype=np.float64), np.array(normals, dtype=np.float64), faces


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mesh")
    ap.add_argument("out")
    ap.add_argument("--height", type=float, default=0.1, help="height of the scaled mesh, m (default 0.1)")
    ap.add_argument("--material", default=os.path.join(os.path.dirname(__file__), "..", "scenes", "figurine_smooth.gltf"))
    a = ap.parse_args()
    if not a.out.endswith(".gltf"):
        sys.exit(f"{a.out}: the output must be a .gltf file")
    if not a.height > 0:
        sys.exit("--height must be positive")
    pos, nrm, faces = read_obj(a.mesh)
    for tri in faces:
        for v, _ in tri:
            if not 0 <= v < len(pos):
                sys.exit(f"{a.mesh}: a face names vertex {v + 1}, which does not exist")
    with_normals = len(nrm) > 0 and all(n >= 0 for tri in faces for _, n in tri)
    # One glTF vertex per (position, normal) pair used.
    index, verts, norms, tris = {}, [], [], []
    if not with_normals:
        acc = np.zeros_like(pos)
        for tri in faces:
            p = [pos[v] for v, _ in tri]
            acc[[v for v, _ in tri]] += np.cross(p[1] - p[0], p[2] - p[0])  # area-weighted
        length = np.linalg.norm(acc, axis=1, keepdims=True)
        vertex_normals = np.where(length > 0, acc / np.maximum(length, 1e-300), [0.0, 1.0, 0.0])
    for tri in faces:
        out = []
        for v, n in tri:
            key = (v, n if with_normals else -1)
            if key not in index:
                index[key] = len(verts)
                verts.append(pos[v])
                norms.append(nrm[n] / max(np.linalg.norm(nrm[n]), 1e-300) if with_normals else vertex_normals[v])
            out.append(index[key])
        tris.append(out)
    verts, norms, tris = np.array(verts), np.array(norms), np.array(tris, dtype=np.uint32)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    scale = a.height / (hi[1] - lo[1])
    verts = (verts - [(lo[0] + hi[0]) / 2, lo[1], (lo[2] + hi[2]) / 2]) * scale
    verts32, norms32 = verts.astype(np.float32), norms.astype(np.float32)

    material = json.load(open(a.material))["materials"][0]
    material["extensions"]["CIDER_lafortune"].pop("field", None)
    bin_name = os.path.splitext(os.path.basename(a.out))[0] + ".bin"
    blobs = [verts32.tobytes(), norms32.tobytes(), tris.tobytes()]
    offsets = np.cumsum([0] + [len(b) for b in blobs])
    gltf = {
        "asset": {"version": "2.0", "generator": "cider scripts/mesh_to_gltf.py",
                  "extras": {"description": f"{os.path.basename(a.mesh)}, {a.height} m high, uniform glaze"}},
        "extensionsUsed": ["CIDER_lafortune"],
        "materials": [material],
        "meshes": [{"name": os.path.splitext(os.path.basename(a.mesh))[0],
                    "primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1}, "indices": 2, "material": 0, "mode": 4}]}],
        "nodes": [{"mesh": 0, "name": os.path.splitext(os.path.basename(a.mesh))[0]}],
        "scene": 0, "scenes": [{"nodes": [0]}],
        "buffers": [{"uri": bin_name, "byteLength": int(offsets[-1])}],
        "bufferViews": [{"buffer": 0, "byteOffset": int(offsets[i]), "byteLength": len(blobs[i]),
                         "target": 34963 if i == 2 else 34962} for i in range(3)],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(verts32), "type": "VEC3",
             "min": verts32.min(axis=0).tolist(), "max": verts32.max(axis=0).tolist()},
            {"bufferView": 1, "componentType": 5126, "count": len(norms32), "type": "VEC3"},
            {"bufferView": 2, "componentType": 5125, "count": int(tris.size), "type": "SCALAR"}],
    }
    with open(os.path.join(os.path.dirname(os.path.abspath(a.out)), bin_name), "wb") as f:
        for b in blobs:
            f.write(b)
    with open(a.out, "w") as f:
        json.dump(gltf, f, indent=1)
    print(f"{a.out}: {len(tris)} triangles, {len(verts32)} vertices, "
          f"{'file' if with_normals else 'area-weighted'} normals, {a.height} m high")


if __name__ == "__main__":
    main()
