#!/usr/bin/env python3
"""Writes the normal-mapped glTF of the --frames reuse benchmark (BENCHMARKS.md, "--frames:
textures and MikkTSpace tangents computed once per run"): a G x G-quad grid (2 G^2 triangles)
with normals and UVs under a normal map and no TANGENT (so loaders compute MikkTSpace), an
emissive quad, and a camera moving over 2 s; the mesh in scene.bin beside it.
    tools/frames-normalmap-gltf.py OUTDIR [G=700]
"""
import json, os, struct, zlib, base64, sys
out = sys.argv[1]
os.makedirs(out, exist_ok=True)
G = int(sys.argv[2]) if len(sys.argv) > 2 else 700
def png(path, n):
    raw = b''.join(b'\0' + bytes(sum(([128, 100 + (x*7) % 100, 230] for x in range(n)), [])) for y in range(n))
    def chunk(t, d):
        c = struct.pack('>I', len(d)) + t + d
        return c + struct.pack('>I', zlib.crc32(t + d) & 0xffffffff)
    open(path, 'wb').write(b'\x89PNG\r\n\x1a\n' + chunk(b'IHDR', struct.pack('>IIBBBBB', n, n, 8, 2, 0, 0, 0)) + chunk(b'IDAT', zlib.compress(raw)) + chunk(b'IEND', b''))
png(os.path.join(out, 'n.png'), 64)
pos, nrm, uv, idx = bytearray(), bytearray(), bytearray(), bytearray()
for j in range(G + 1):
    for i in range(G + 1):
        x, z = i / G * 4 - 2, j / G * 4 - 2
        pos += struct.pack('<3f', x, 0.02 * ((i * 13 + j * 7) % 5), z)
        nrm += struct.pack('<3f', 0, 1, 0)
        uv += struct.pack('<2f', i / G * 8, j / G * 8)
for j in range(G):
    for i in range(G):
        a = j * (G + 1) + i; b = a + 1; c = a + G + 1; d = c + 1
        idx += struct.pack('<6I', a, c, b, b, c, d)
lp = struct.pack('<12f', -1, 3, -1, 1, 3, -1, 1, 3, 1, -1, 3, 1) + struct.pack('<6I', 0, 1, 2, 0, 2, 3)
times = struct.pack('<2f', 0, 2); tr = struct.pack('<6f', 0, 2, 5, 1, 2, 5)
parts = [pos, nrm, uv, idx, lp[:48], lp[48:], times, tr]
blob = b''; views = []
for p in parts:
    views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(p)}); blob += bytes(p)
n = (G + 1) ** 2
accs = [{"bufferView": 0, "componentType": 5126, "count": n, "type": "VEC3", "min": [-2, 0, -2], "max": [2, 0.1, 2]},
 {"bufferView": 1, "componentType": 5126, "count": n, "type": "VEC3"},
 {"bufferView": 2, "componentType": 5126, "count": n, "type": "VEC2"},
 {"bufferView": 3, "componentType": 5125, "count": 6 * G * G, "type": "SCALAR"},
 {"bufferView": 4, "componentType": 5126, "count": 4, "type": "VEC3", "min": [-1, 3, -1], "max": [1, 3, 1]},
 {"bufferView": 5, "componentType": 5125, "count": 6, "type": "SCALAR"},
 {"bufferView": 6, "componentType": 5126, "count": 2, "type": "SCALAR", "min": [0], "max": [2]},
 {"bufferView": 7, "componentType": 5126, "count": 2, "type": "VEC3"}]
open(os.path.join(out, 'scene.bin'), 'wb').write(blob)
doc = {"asset": {"version": "2.0"}, "extensionsUsed": ["KHR_materials_emissive_strength"], "scene": 0, "scenes": [{"nodes": [0, 1]}],
 "nodes": [{"mesh": 0}, {"camera": 0, "translation": [0, 2, 5], "rotation": [-0.1305262, 0, 0, 0.9914449]}],
 "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2}, "indices": 3, "material": 0},
   {"attributes": {"POSITION": 4}, "indices": 5, "material": 1}]}],
 "cameras": [{"type": "perspective", "perspective": {"yfov": 0.9, "znear": 0.01}}],
 "materials": [{"pbrMetallicRoughness": {"metallicFactor": 0, "roughnessFactor": 1}, "normalTexture": {"index": 0}},
   {"emissiveFactor": [1, 1, 1], "extensions": {"KHR_materials_emissive_strength": {"emissiveStrength": 5}}}],
 "textures": [{"source": 0}], "images": [{"uri": "n.png"}],
 "animations": [{"samplers": [{"input": 6, "output": 7, "interpolation": "LINEAR"}], "channels": [{"sampler": 0, "target": {"node": 1, "path": "translation"}}]}],
 "accessors": accs, "bufferViews": views, "buffers": [{"byteLength": len(blob), "uri": "scene.bin"}]}
json.dump(doc, open(os.path.join(out, 'scene.gltf'), 'w'))
