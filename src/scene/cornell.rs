//! The built-in Cornell box, from the published Cornell University measurements
//! (geometry in millimetres, camera 35 mm lens on a 25 mm film at (278, 273, −800)). Reflectances
//! are the usual RGB reductions of the measured spectra; the light's radiance (17, 12, 4) is the
//! common RGB stand-in for its measured spectral emission.

use crate::camera::{Camera, FovAxis, Projection};
use crate::material::Material;
use crate::math::{Rgb, Vec3};
use crate::scene::{Filter, Scene};

const WHITE: Rgb = Rgb::new(0.725, 0.71, 0.68);
const RED: Rgb = Rgb::new(0.63, 0.065, 0.05);
const GREEN: Rgb = Rgb::new(0.14, 0.45, 0.091);
pub const LIGHT_RADIANCE: Rgb = Rgb::new(17.0, 12.0, 4.0);

type Quad = [[f32; 3]; 4];

const FLOOR: Quad = [
    [552.8, 0.0, 0.0],
    [0.0, 0.0, 0.0],
    [0.0, 0.0, 559.2],
    [549.6, 0.0, 559.2],
];
const CEILING: Quad = [
    [556.0, 548.8, 0.0],
    [556.0, 548.8, 559.2],
    [0.0, 548.8, 559.2],
    [0.0, 548.8, 0.0],
];
const BACK: Quad = [
    [549.6, 0.0, 559.2],
    [0.0, 0.0, 559.2],
    [0.0, 548.8, 559.2],
    [556.0, 548.8, 559.2],
];
const RIGHT_GREEN: Quad = [
    [0.0, 0.0, 559.2],
    [0.0, 0.0, 0.0],
    [0.0, 548.8, 0.0],
    [0.0, 548.8, 559.2],
];
const LEFT_RED: Quad = [
    [552.8, 0.0, 0.0],
    [549.6, 0.0, 559.2],
    [556.0, 548.8, 559.2],
    [556.0, 548.8, 0.0],
];
// The light sits 0.1 mm below the ceiling so the two never coincide.
const LIGHT: Quad = [
    [343.0, 548.7, 227.0],
    [343.0, 548.7, 332.0],
    [213.0, 548.7, 332.0],
    [213.0, 548.7, 227.0],
];
const SHORT_BLOCK: [Quad; 5] = [
    [
        [130.0, 165.0, 65.0],
        [82.0, 165.0, 225.0],
        [240.0, 165.0, 272.0],
        [290.0, 165.0, 114.0],
    ],
    [
        [290.0, 0.0, 114.0],
        [290.0, 165.0, 114.0],
        [240.0, 165.0, 272.0],
        [240.0, 0.0, 272.0],
    ],
    [
        [130.0, 0.0, 65.0],
        [130.0, 165.0, 65.0],
        [290.0, 165.0, 114.0],
        [290.0, 0.0, 114.0],
    ],
    [
        [82.0, 0.0, 225.0],
        [82.0, 165.0, 225.0],
        [130.0, 165.0, 65.0],
        [130.0, 0.0, 65.0],
    ],
    [
        [240.0, 0.0, 272.0],
        [240.0, 165.0, 272.0],
        [82.0, 165.0, 225.0],
        [82.0, 0.0, 225.0],
    ],
];
const TALL_BLOCK: [Quad; 5] = [
    [
        [423.0, 330.0, 247.0],
        [265.0, 330.0, 296.0],
        [314.0, 330.0, 456.0],
        [472.0, 330.0, 406.0],
    ],
    [
        [423.0, 0.0, 247.0],
        [423.0, 330.0, 247.0],
        [472.0, 330.0, 406.0],
        [472.0, 0.0, 406.0],
    ],
    [
        [472.0, 0.0, 406.0],
        [472.0, 330.0, 406.0],
        [314.0, 330.0, 456.0],
        [314.0, 0.0, 456.0],
    ],
    [
        [314.0, 0.0, 456.0],
        [314.0, 330.0, 456.0],
        [265.0, 330.0, 296.0],
        [265.0, 0.0, 296.0],
    ],
    [
        [265.0, 0.0, 296.0],
        [265.0, 330.0, 296.0],
        [423.0, 330.0, 247.0],
        [423.0, 0.0, 247.0],
    ],
];

/// Adds a quad as two triangles, wound so that its normal faces `towards` (a point or direction
/// the front side must see).
fn add_quad(scene: &mut Scene, q: &Quad, material: u32, towards: Vec3) {
    let mut p: Vec<Vec3> = q.iter().map(|v| Vec3::from_array(*v)).collect();
    let centre = (p[0] + p[1] + p[2] + p[3]) * 0.25;
    if (p[1] - p[0]).cross(p[2] - p[0]).dot(towards - centre) < 0.0 {
        p.reverse();
    }
    scene.add_mesh(&p, &[], &[], &[[0, 1, 2], [0, 2, 3]], material, true);
}

pub fn cornell_box() -> Scene {
    let mut s = Scene::empty("<built-in cornell box>");
    for (name, c) in [("white", WHITE), ("red", RED), ("green", GREEN)] {
        s.materials.push(Material::diffuse(name, c));
    }
    s.materials
        .push(Material::diffuse("light", Rgb::splat(0.78)));
    let inside = Vec3::new(278.0, 274.0, 280.0);
    for q in [&FLOOR, &CEILING, &BACK] {
        add_quad(&mut s, q, 0, inside);
    }
    add_quad(&mut s, &LEFT_RED, 1, inside);
    add_quad(&mut s, &RIGHT_GREEN, 2, inside);
    for (block, centre) in [
        (&SHORT_BLOCK, Vec3::new(186.0, 82.5, 169.0)),
        (&TALL_BLOCK, Vec3::new(368.5, 165.0, 351.0)),
    ] {
        for q in block.iter() {
            let c = (Vec3::from_array(q[0]) + Vec3::from_array(q[2])) * 0.5;
            // Outward: away from the block's centre.
            add_quad(&mut s, q, 0, c + (c - centre));
        }
    }
    let first_light = s.triangles.len();
    add_quad(&mut s, &LIGHT, 3, Vec3::new(278.0, 0.0, 279.5));
    s.make_area_lights(first_light, LIGHT_RADIANCE, false);
    s.camera = Camera {
        to_world: Camera::look_at(
            Vec3::new(278.0, 273.0, -800.0),
            Vec3::new(278.0, 273.0, -799.0),
            Vec3::Y,
        ),
        projection: Projection::Perspective {
            fov: 39.3077,
            fov_axis: FovAxis::Smaller,
        },
        near_clip: 10.0,
        far_clip: 2800.0,
        aperture_radius: 0.0,
        focus_distance: 1000.0,
    };
    s.film.width = 512;
    s.film.height = 512;
    s.film.filter = Filter::Tent;
    // The built-in scene is what `microrender render` shows first: a few seconds on two cores.
    // At equal cost more pixel samples with fewer gather rays beat the reverse (BENCHMARKS.md).
    s.spp = 8;
    s.integrator.max_depth = -1;
    // Photon-mapping parameters in millimetres. YafaRay's defaults (diffuse_radius 0.1,
    // caustic_radius 0.25, fg_min_pathlen 0.2) assume scenes a few units across; here the box is
    // 550 mm, so they are set for its scale: with 100k photon paths the box holds about 0.1
    // photons/mm², so the 50 nearest lie within ~12 mm and a 25 mm search radius rarely binds;
    // gather paths shorter than 30 mm (corners) continue rather than read the radiance map.
    s.integrator.params = [
        ("diffuse_radius", "25"),
        ("caustic_radius", "10"),
        ("fg_min_pathlen", "30"),
        ("fg_samples", "8"),
        // Photons bounce until Russian roulette ends them: YafaRay's 3 leaves the box ~3% dark.
        ("bounces", "16"),
    ]
    .iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect();
    s
}
