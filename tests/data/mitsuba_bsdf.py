"""Generates mitsuba_bsdf.json: Mitsuba 3 (scalar_rgb) BSDF values that tests/materials.rs
compares microrender's materials against.

    python -m venv venv && venv/bin/pip install mitsuba
    venv/bin/python tests/data/mitsuba_bsdf.py > tests/data/mitsuba_bsdf.json

Each case: our parameters (`params`), the Mitsuba plugin dictionary built from them, and for
seeded direction pairs (local frame, `wo` = Mitsuba's si.wi) Mitsuba's eval (f·cos) and pdf; for
delta parts, sample weights at chosen component samples.
"""
import json
import math
import random

import mitsuba as mi

mi.set_variant("scalar_rgb")


def rgb(v):
    return {"type": "rgb", "value": list(v)}


def to_mitsuba(p):
    k = p["kind"]
    if k == "diffuse":
        return {"type": "diffuse", "reflectance": rgb(p["rho"])}
    if k == "conductor":
        d = {"type": "conductor" if p["alpha"] == 0 else "roughconductor",
             "eta": rgb(p["eta"]), "k": rgb(p["k"]), "specular_reflectance": rgb(p["specular"])}
        if p["alpha"] > 0:
            d.update(alpha=p["alpha"], distribution=p["distribution"])
        return d
    if k == "plastic":
        d = {"type": "plastic" if p["alpha"] == 0 else "roughplastic",
             "diffuse_reflectance": rgb(p["rho"]), "specular_reflectance": rgb(p["specular"]),
             "int_ior": p["eta"], "ext_ior": 1.0, "nonlinear": p["nonlinear"]}
        if p["alpha"] > 0:
            d.update(alpha=p["alpha"], distribution=p["distribution"])
        return d
    if k == "dielectric":
        d = {"type": "dielectric" if p["alpha"] == 0 else "roughdielectric",
             "int_ior": p["eta"], "ext_ior": 1.0,
             "specular_reflectance": rgb(p["reflect"]), "specular_transmittance": rgb(p["transmit"])}
        if p["alpha"] > 0:
            d.update(alpha=p["alpha"], distribution=p["distribution"])
        return d
    if k == "principled":
        d = {"type": "principled", "base_color": rgb(p["base_color"]), "roughness": p["roughness"]}
        for key in ("metallic", "spec_trans", "eta", "specular"):
            if key in p:
                d[key] = p[key]
        return d
    if k == "thindielectric":
        return {"type": "thindielectric", "int_ior": p["eta"], "ext_ior": 1.0,
                "specular_reflectance": rgb(p["reflect"]), "specular_transmittance": rgb(p["transmit"])}
    raise ValueError(k)


def sphere(rng):
    z = rng.uniform(-1, 1)
    phi = rng.uniform(0, 2 * math.pi)
    r = math.sqrt(max(0.0, 1 - z * z))
    return [r * math.cos(phi), r * math.sin(phi), z]


CASES = [
    {"kind": "diffuse", "rho": [0.2, 0.5, 0.8]},
    {"kind": "conductor", "eta": [0.2, 0.92, 1.1], "k": [3.9, 2.45, 2.14], "specular": [1, 1, 1], "alpha": 0.0},
    {"kind": "conductor", "eta": [0.0, 0.0, 0.0], "k": [1, 1, 1], "specular": [1, 1, 1], "alpha": 0.0},
    {"kind": "conductor", "eta": [1.65746, 0.880369, 0.521229], "k": [9.22387, 6.26952, 4.837],
     "specular": [0.578596] * 3, "alpha": 0.02, "distribution": "ggx"},
    {"kind": "conductor", "eta": [0.2, 0.92, 1.1], "k": [3.9, 2.45, 2.14], "specular": [1, 0.9, 0.8],
     "alpha": 0.3, "distribution": "ggx"},
    {"kind": "conductor", "eta": [0.2, 0.92, 1.1], "k": [3.9, 2.45, 2.14], "specular": [1, 1, 1],
     "alpha": 0.2, "distribution": "beckmann"},
    {"kind": "plastic", "rho": [0.8, 0.5, 0.2], "specular": [1, 1, 1], "eta": 1.5, "alpha": 0.0,
     "nonlinear": False},
    {"kind": "plastic", "rho": [0.8, 0.5, 0.2], "specular": [1, 1, 1], "eta": 1.5, "alpha": 0.0,
     "nonlinear": True},
    {"kind": "plastic", "rho": [0.8, 0.8, 0.8], "specular": [1, 1, 1], "eta": 1.5, "alpha": 0.2,
     "nonlinear": True, "distribution": "ggx"},
    {"kind": "plastic", "rho": [0.6, 0.3, 0.1], "specular": [1, 1, 1], "eta": 1.5, "alpha": 0.05,
     "nonlinear": True, "distribution": "ggx"},
    {"kind": "plastic", "rho": [0.6, 0.3, 0.1], "specular": [0.5, 0.5, 0.5], "eta": 1.49, "alpha": 0.3,
     "nonlinear": False, "distribution": "beckmann"},
    {"kind": "dielectric", "eta": 1.5, "alpha": 0.0, "reflect": [1, 1, 1], "transmit": [1, 1, 1]},
    {"kind": "dielectric", "eta": 1.5, "alpha": 0.1, "reflect": [1, 1, 1], "transmit": [1, 1, 1],
     "distribution": "ggx"},
    {"kind": "dielectric", "eta": 1.33, "alpha": 0.4, "reflect": [1, 1, 1], "transmit": [0.9, 0.8, 0.7],
     "distribution": "ggx"},
    {"kind": "dielectric", "eta": 1.5, "alpha": 0.25, "reflect": [1, 1, 1], "transmit": [1, 1, 1],
     "distribution": "beckmann"},
    {"kind": "thindielectric", "eta": 1.5, "reflect": [1, 1, 1], "transmit": [1, 1, 1]},
    # Principled: Mitsuba's own lobes (src/scene/load/pbr.rs), metals included.
    {"kind": "principled", "base_color": [0.8, 0.5, 0.2], "roughness": 0.4},
    {"kind": "principled", "base_color": [0.3, 0.6, 0.9], "roughness": 0.8, "specular": 0.3},
    {"kind": "principled", "base_color": [0.9, 0.9, 0.9], "roughness": 0.15, "eta": 1.33},
    {"kind": "principled", "base_color": [0.7, 0.8, 0.9], "roughness": 0.3, "spec_trans": 0.6,
     "eta": 1.45},
    {"kind": "principled", "base_color": [0.9, 0.7, 0.5], "roughness": 0.5, "spec_trans": 1.0},
    {"kind": "principled", "base_color": [0.9, 0.6, 0.3], "roughness": 0.3, "metallic": 1.0},
    {"kind": "principled", "base_color": [0.3, 0.6, 0.9], "roughness": 0.5, "metallic": 0.5},
    {"kind": "principled", "base_color": [0.8, 0.8, 0.6], "roughness": 0.2, "metallic": 0.3,
     "spec_trans": 0.5, "eta": 1.4},
    # No coat: Burley's diffuse alone.
    {"kind": "principled", "base_color": [0.8, 0.5, 0.2], "roughness": 0.5, "specular": 0.0},
    {"kind": "principled", "base_color": [0.8, 0.5, 0.2], "roughness": 0.5, "eta": 1.0},
]


def transmits(p):
    return p["kind"] in ("dielectric", "thindielectric") or p.get("spec_trans", 0) > 0


def main():
    rng = random.Random(7)
    out = []
    ctx = mi.BSDFContext()
    for p in CASES:
        bsdf = mi.load_dict(to_mitsuba(p))
        pairs = []
        for _ in range(40):
            wo, wi = sphere(rng), sphere(rng)
            if not transmits(p):
                wo[2], wi[2] = abs(wo[2]), abs(wi[2])
            elif rng.random() < 0.5:
                wi[2] = math.copysign(wi[2], wo[2])
            # Near-specular pairs exercise the peak of narrow lobes.
            if rng.random() < 0.3 and wo[2] > 0:
                wi = [-wo[0] + rng.gauss(0, 0.05), -wo[1] + rng.gauss(0, 0.05), wo[2]]
                n = math.sqrt(sum(x * x for x in wi))
                wi = [x / n for x in wi]
            si = mi.SurfaceInteraction3f()
            si.p = [0, 0, 0]
            si.n = [0, 0, 1]
            si.sh_frame = mi.Frame3f(si.n)
            si.wi = wo
            e = bsdf.eval(ctx, si, mi.Vector3f(wi))
            pdf = bsdf.pdf(ctx, si, mi.Vector3f(wi))
            pairs.append({"wo": wo, "wi": wi, "eval": [e[0], e[1], e[2]], "pdf": float(pdf)})
        samples = []
        for _ in range(12):
            wo = sphere(rng)
            if not transmits(p):
                wo[2] = abs(wo[2])
            si = mi.SurfaceInteraction3f()
            si.p = [0, 0, 0]
            si.n = [0, 0, 1]
            si.sh_frame = mi.Frame3f(si.n)
            si.wi = wo
            for s1 in (0.001, 0.999):
                bs, w = bsdf.sample(ctx, si, s1, [0.3, 0.6])
                delta = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
                if not delta or bs.pdf == 0:
                    continue
                samples.append({"wo": wo, "u_lobe": s1, "wi": list(bs.wo), "weight": [w[0], w[1], w[2]],
                                "pdf": float(bs.pdf), "eta": float(bs.eta)})
        out.append({"params": p, "pairs": pairs, "delta_samples": samples})
    print(json.dumps({"mitsuba": mi.__version__, "variant": "scalar_rgb", "cases": out}, separators=(",", ":")))


main()
