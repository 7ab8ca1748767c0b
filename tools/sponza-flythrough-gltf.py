#!/usr/bin/env python3
"""Writes an animated glTF of the Sponza atrium for the --frames benchmark (../shared's OBJ stays
where it is; the output goes to an ignored folder): the geometry of sponza.obj, one grey
double-sided diffuse material (as sponza.xml; KHR_materials_specular 0: no coat), its area
light as an emissive quad under the roof, and sponza.xml's camera flying 3 units towards its
target over 2 s (LINEAR keys). With --moving-light the camera stands, and a point light
(KHR_lights_punctual, 10⁵ cd: about 146 W/sr) crosses the atrium at 4 units' height from x = −8
to x = 8 over the 2 s instead: frames where the lights alone change.
    tools/sponza-flythrough-gltf.py ../shared/scenes/sponza-dabrovic/sponza.obj .bench/flythrough.gltf
    tools/sponza-flythrough-gltf.py ../shared/scenes/sponza-dabrovic/sponza.obj .bench/lamp.gltf --moving-light
"""
import base64, json, math, struct, sys

obj, out = sys.argv[1], sys.argv[2]
moving_light = '--moving-light' in sys.argv[3:]
verts, tris = [], []
for line in open(obj):
    if line.startswith('v '):
        verts.append(tuple(float(x) for x in line.split()[1:4]))
    elif line.startswith('f '):
        idx = [int(t.split('/')[0]) for t in line.split()[1:]]
        idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
        for k in range(1, len(idx) - 1):
            tris.append((idx[0], idx[k], idx[k + 1]))
# The light: corner (-10, 15.6, -3), edges (20, 0, 0) and (0, 0, 6), facing down.
base = len(verts)
verts += [(-10, 15.6, -3), (10, 15.6, -3), (10, 15.6, 3), (-10, 15.6, 3)]
# Wound so that the normal faces down (−y): flipped if the cross product points up.
light = [(base, base + 1, base + 2), (base, base + 2, base + 3)]
e1 = [verts[base + 1][i] - verts[base][i] for i in range(3)]
e2 = [verts[base + 2][i] - verts[base][i] for i in range(3)]
ny = e1[2] * e2[0] - e1[0] * e2[2]
if ny > 0:
    light = [(a, c, b) for a, b, c in light]
pos = b''.join(struct.pack('<3f', *v) for v in verts)
ib = b''.join(struct.pack('<3I', *t) for t in tris)
il = b''.join(struct.pack('<3I', *t) for t in light)
origin = (7.164896, 3.388182, -2.231596)
target = (-2.146986, 1.661487, 7.461062)
d = [target[i] - origin[i] for i in range(3)]
n = math.sqrt(sum(x * x for x in d))
d = [x / n for x in d]
# Rotation taking the camera's -z to d with +y up: basis x = normalize(d × up)... as columns.
up = (0.0, 1.0, 0.0)
zc = [-x for x in d]
xc = [up[1] * zc[2] - up[2] * zc[1], up[2] * zc[0] - up[0] * zc[2], up[0] * zc[1] - up[1] * zc[0]]
xn = math.sqrt(sum(x * x for x in xc)); xc = [x / xn for x in xc]
yc = [zc[1] * xc[2] - zc[2] * xc[1], zc[2] * xc[0] - zc[0] * xc[2], zc[0] * xc[1] - zc[1] * xc[0]]
m = [[xc[0], yc[0], zc[0]], [xc[1], yc[1], zc[1]], [xc[2], yc[2], zc[2]]]
w = math.sqrt(max(0.0, 1 + m[0][0] + m[1][1] + m[2][2])) / 2
q = [(m[2][1] - m[1][2]) / (4 * w), (m[0][2] - m[2][0]) / (4 * w), (m[1][0] - m[0][1]) / (4 * w), w]
times = struct.pack('<2f', 0.0, 2.0)
end = tuple(origin[i] + 3.0 * d[i] for i in range(3))
lamp_from, lamp_to = (-8.0, 4.0, 0.0), (8.0, 4.0, 0.0)
trans = struct.pack('<6f', *(lamp_from + lamp_to if moving_light else origin + end))
blob = pos + ib + il + times + trans
views, off = [], 0
for part in (pos, ib, il, times, trans):
    views.append({"buffer": 0, "byteOffset": off, "byteLength": len(part)})
    off += len(part)
lo = [min(v[i] for v in verts) for i in range(3)]
hi = [max(v[i] for v in verts) for i in range(3)]
doc = {
    "asset": {"version": "2.0", "generator": "microrender tools/sponza-flythrough-gltf.py"},
    "extensionsUsed": ["KHR_materials_emissive_strength", "KHR_materials_specular"],
    "scene": 0,
    "scenes": [{"nodes": [0, 1, 2]}],
    "nodes": [{"mesh": 0}, {"mesh": 1}, {"camera": 0, "translation": list(origin), "rotation": q}],
    "cameras": [{"type": "perspective", "perspective": {
        "yfov": 2 * math.atan(math.tan(math.radians(37.5)) * 9 / 16), "aspectRatio": 16 / 9, "znear": 0.01}}],
    "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1, "material": 0}]},
               {"primitives": [{"attributes": {"POSITION": 0}, "indices": 2, "material": 1}]}],
    "materials": [
        {"name": "Grey", "doubleSided": True, "extensions": {"KHR_materials_specular": {"specularFactor": 0}},
         "pbrMetallicRoughness": {"baseColorFactor": [0.6, 0.6, 0.6, 1], "metallicFactor": 0, "roughnessFactor": 1}},
        {"name": "Light", "emissiveFactor": [7.0 / 7.5, 1.0, 7.0 / 7.5],
         "extensions": {"KHR_materials_emissive_strength": {"emissiveStrength": 7.5}},
         "pbrMetallicRoughness": {"baseColorFactor": [0, 0, 0, 1], "metallicFactor": 0, "roughnessFactor": 1}}],
    "accessors": [
        {"bufferView": 0, "componentType": 5126, "count": len(verts), "type": "VEC3", "min": lo, "max": hi},
        {"bufferView": 1, "componentType": 5125, "count": 3 * len(tris), "type": "SCALAR"},
        {"bufferView": 2, "componentType": 5125, "count": 6, "type": "SCALAR"},
        {"bufferView": 3, "componentType": 5126, "count": 2, "type": "SCALAR", "min": [0.0], "max": [2.0]},
        {"bufferView": 4, "componentType": 5126, "count": 2, "type": "VEC3"}],
    "bufferViews": views,
    "buffers": [{"byteLength": len(blob), "uri": out.rsplit('/', 1)[-1].rsplit('.', 1)[0] + '.bin'}],
    "animations": [{"name": "fly", "samplers": [{"input": 3, "output": 4, "interpolation": "LINEAR"}],
                    "channels": [{"sampler": 0, "target": {"node": 2, "path": "translation"}}]}],
}
if moving_light:
    doc["extensionsUsed"].append("KHR_lights_punctual")
    doc["extensions"] = {"KHR_lights_punctual": {"lights": [{"type": "point", "intensity": 1e5}]}}
    doc["nodes"].append({"translation": list(lamp_from), "extensions": {"KHR_lights_punctual": {"light": 0}}})
    doc["scenes"][0]["nodes"].append(3)
    doc["animations"][0]["channels"][0]["target"]["node"] = 3
open(out.rsplit('.', 1)[0] + '.bin', 'wb').write(blob)
json.dump(doc, open(out, 'w'))
if moving_light:
    print(f"{out}: {len(tris)} triangles, a point light {lamp_from} → {lamp_to} over 2 s")
else:
    print(f"{out}: {len(tris)} triangles, camera {origin} → {tuple(round(x, 3) for x in end)} over 2 s")
