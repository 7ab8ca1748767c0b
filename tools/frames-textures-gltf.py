#!/usr/bin/env python3
"""Writes the texture-heavy glTF of the --frames reuse benchmark (BENCHMARKS.md, "--frames:
textures and MikkTSpace tangents computed once per run"): K quads, each with its own N x N RGB
PNG, an emissive quad, and a camera moving over 2 s.
    tools/frames-textures-gltf.py OUTDIR [N=2048] [K=8]
then: microrender render OUTDIR/scene.gltf --frames 0..11 --fps 6 --integrator path \
          --width 64 --height 36 --spp 1 -o OUTDIR/f_##.png
"""
import json, os, struct, zlib, base64, sys
out = sys.argv[1]
os.makedirs(out, exist_ok=True)
N = int(sys.argv[2]) if len(sys.argv) > 2 else 2048
K = int(sys.argv[3]) if len(sys.argv) > 3 else 8
def png(path, n, seed):
    rows = []
    for y in range(n):
        r = bytearray(1 + 3 * n)
        v = (y * 7 + seed * 31) & 255
        for x in range(0, 3 * n, 3):
            r[1 + x] = (x // 3 * 3 + v) & 255
            r[2 + x] = (y + seed * 50) & 255
            r[3 + x] = ((x // 3) ^ y) & 255
        rows.append(bytes(r))
    raw = b''.join(rows)
    def chunk(t, d):
        c = struct.pack('>I', len(d)) + t + d
        return c + struct.pack('>I', zlib.crc32(t + d) & 0xffffffff)
    data = b'\x89PNG\r\n\x1a\n' + chunk(b'IHDR', struct.pack('>IIBBBBB', n, n, 8, 2, 0, 0, 0)) + chunk(b'IDAT', zlib.compress(raw, 1)) + chunk(b'IEND', b'')
    open(path, 'wb').write(data)
for k in range(K):
    png(os.path.join(out, f't{k}.png'), N, k)
# K quads side by side on the floor y=0, each 1x1, plus a light above.
pos, uv, idx = [], [], []
prims = []
blob = b''
views = []
accs = []
def add(data, target=None):
    global blob
    off = len(blob); blob += data
    while len(blob) % 4: blob += b'\0'
    v = {"buffer": 0, "byteOffset": off, "byteLength": len(data)}
    if target: v["target"] = target
    views.append(v); return len(views) - 1
for k in range(K):
    x0 = k - K / 2
    p = [(x0, 0, -1), (x0 + 1, 0, -1), (x0 + 1, 0, 1), (x0, 0, 1)]
    t = [(0, 0), (1, 0), (1, 1), (0, 1)]
    pv = add(b''.join(struct.pack('<3f', *q) for q in p), 34962)
    accs.append({"bufferView": pv, "componentType": 5126, "count": 4, "type": "VEC3", "min": [x0, 0, -1], "max": [x0 + 1, 0, 1]})
    tv = add(b''.join(struct.pack('<2f', *q) for q in t), 34962)
    accs.append({"bufferView": tv, "componentType": 5126, "count": 4, "type": "VEC2"})
    iv = add(struct.pack('<6I', 0, 2, 1, 0, 3, 2), 34963)
    accs.append({"bufferView": iv, "componentType": 5125, "count": 6, "type": "SCALAR"})
    prims.append({"attributes": {"POSITION": len(accs) - 3, "TEXCOORD_0": len(accs) - 2}, "indices": len(accs) - 1, "material": k})
lp = [(-2, 3, -1), (2, 3, -1), (2, 3, 1), (-2, 3, 1)]
pv = add(b''.join(struct.pack('<3f', *q) for q in lp), 34962)
accs.append({"bufferView": pv, "componentType": 5126, "count": 4, "type": "VEC3", "min": [-2, 3, -1], "max": [2, 3, 1]})
iv = add(struct.pack('<6I', 0, 1, 2, 0, 2, 3), 34963)
accs.append({"bufferView": iv, "componentType": 5125, "count": 6, "type": "SCALAR"})
prims.append({"attributes": {"POSITION": len(accs) - 2}, "indices": len(accs) - 1, "material": K})
tv = add(struct.pack('<2f', 0, 2))
accs.append({"bufferView": tv, "componentType": 5126, "count": 2, "type": "SCALAR", "min": [0], "max": [2]})
trv = add(struct.pack('<6f', 0, 2, 6, 1, 2, 6))
accs.append({"bufferView": trv, "componentType": 5126, "count": 2, "type": "VEC3"})
mats = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": k}, "metallicFactor": 0, "roughnessFactor": 1}} for k in range(K)]
mats.append({"emissiveFactor": [1, 1, 1], "extensions": {"KHR_materials_emissive_strength": {"emissiveStrength": 5}}})
doc = {"asset": {"version": "2.0"}, "extensionsUsed": ["KHR_materials_emissive_strength"],
  "scene": 0, "scenes": [{"nodes": [0, 1]}],
  "nodes": [{"mesh": 0}, {"camera": 0, "translation": [0, 2, 6], "rotation": [-0.1305262, 0, 0, 0.9914449]}],
  "meshes": [{"primitives": prims}],
  "cameras": [{"type": "perspective", "perspective": {"yfov": 0.9, "znear": 0.01}}],
  "materials": mats,
  "textures": [{"source": k} for k in range(K)],
  "images": [{"uri": f"t{k}.png"} for k in range(K)],
  "animations": [{"samplers": [{"input": len(accs) - 2, "output": len(accs) - 1, "interpolation": "LINEAR"}], "channels": [{"sampler": 0, "target": {"node": 1, "path": "translation"}}]}],
  "accessors": accs, "bufferViews": views,
  "buffers": [{"byteLength": len(blob), "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}]}
json.dump(doc, open(os.path.join(out, 'scene.gltf'), 'w'))
