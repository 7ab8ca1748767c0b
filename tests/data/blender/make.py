"""Makes the Blender reference scenes that tests/gltf_loader.rs compares: a small scene of four
Principled BSDF spheres on a plane under a white world of radiance 1, exported by Blender's own
glTF exporter and rendered by Cycles (160x64, 32-bit float EXR) as the reference.

Two scenes, same camera, world, floor and Cycles settings:
  * default: spheres.glb + cycles.exr, dielectric and metal spheres (no coat).
  * `coat`:  coated.glb + coated.exr, spheres with the Principled Coat layer (Coat IOR 1.5,
    Coat Tint white), which the exporter writes as KHR_materials_clearcoat; and coated.mtl,
    the same materials as its OBJ exporter writes them with the PBR extensions.

    pip install bpy        # Blender 5.0.1 as a Python module
    python3 tests/data/blender/make.py -- tests/data/blender 4096        # spheres.glb, cycles.exr
    python3 tests/data/blender/make.py -- tests/data/blender 2048 coat   # coated.glb, coated.exr
"""
import bpy, sys, math
out = sys.argv[sys.argv.index("--") + 1]
spp = int(sys.argv[sys.argv.index("--") + 2])
coat = sys.argv[sys.argv.index("--") + 3:] == ["coat"]
bpy.ops.wm.read_factory_settings(use_empty=True)
sc = bpy.context.scene
def mat(name, base, rough, metal=0.0, coat_w=None, coat_r=None):
    m = bpy.data.materials.new(name); m.use_nodes = True
    p = m.node_tree.nodes["Principled BSDF"]
    p.inputs["Base Color"].default_value = (*base, 1.0)
    p.inputs["Roughness"].default_value = rough
    p.inputs["Metallic"].default_value = metal
    if coat_w is not None:  # Coat IOR (1.5) and Coat Tint (white) stay at their defaults
        p.inputs["Coat Weight"].default_value = coat_w
        p.inputs["Coat Roughness"].default_value = coat_r
    return m
if coat:  # (base, roughness, metallic, coat weight, coat roughness)
    specs = [((0.6, 0.05, 0.05), 0.6, 0.0, 1.0, 0.05), ((0.9, 0.9, 0.9), 1.0, 0.0, 0.5, 0.25),
             ((0.9, 0.6, 0.3), 0.5, 1.0, 1.0, 0.1), ((0.05, 0.1, 0.4), 0.3, 0.0, 1.0, 0.3)]
else:
    specs = [((0.8, 0.5, 0.2), 0.4, 0.0), ((0.9, 0.9, 0.9), 0.8, 0.0), ((0.9, 0.6, 0.3), 0.3, 1.0), ((0.3, 0.6, 0.9), 0.5, 0.5)]
for i, spec in enumerate(specs):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=48, ring_count=24, radius=0.9, location=(-3 + 2 * i, 0, 0))
    bpy.ops.object.shade_smooth()
    bpy.context.object.data.materials.append(mat(f"s{i}", *spec))
bpy.ops.mesh.primitive_plane_add(size=40, location=(0, 0, -0.9))
bpy.context.object.data.materials.append(mat("floor", (0.5, 0.5, 0.5), 0.6))
cam = bpy.data.cameras.new("cam"); cam.sensor_fit = 'VERTICAL'; cam.angle_y = math.radians(30)
co = bpy.data.objects.new("cam", cam); sc.collection.objects.link(co); sc.camera = co
co.location = (0, -9, 1.2)
direction = -co.location; co.rotation_euler = direction.to_track_quat('-Z', 'Y').to_euler()
world = bpy.data.worlds.new("w"); sc.world = world; world.use_nodes = True
world.node_tree.nodes["Background"].inputs["Color"].default_value = (1, 1, 1, 1)
world.node_tree.nodes["Background"].inputs["Strength"].default_value = 1.0
sc.render.engine = 'CYCLES'; sc.cycles.samples = spp; sc.cycles.use_denoising = False; sc.cycles.use_adaptive_sampling = False
sc.cycles.max_bounces = 64; sc.cycles.diffuse_bounces = 64; sc.cycles.glossy_bounces = 64
sc.cycles.transmission_bounces = 64; sc.cycles.transparent_max_bounces = 64
sc.cycles.caustics_reflective = True; sc.cycles.caustics_refractive = True
sc.cycles.sample_clamp_indirect = 0; sc.cycles.sample_clamp_direct = 0
sc.cycles.filter_width = 0.01
sc.render.resolution_x, sc.render.resolution_y, sc.render.resolution_percentage = 160, 64, 100
sc.view_settings.view_transform = 'Standard'; sc.view_settings.look = 'None'
sc.render.image_settings.file_format = 'OPEN_EXR'; sc.render.image_settings.color_depth = '32'
sc.render.filepath = out + ("/coated.exr" if coat else "/cycles.exr")
bpy.ops.export_scene.gltf(filepath=out + ("/coated.glb" if coat else "/spheres.glb"), export_format='GLB', export_cameras=True)
if coat:
    # The same materials through Blender's OBJ exporter with its PBR extensions (only the .mtl
    # is kept: tests/gltf_loader.rs reads it against the glb's materials).
    import os, shutil, tempfile
    tmp = tempfile.mkdtemp()
    bpy.ops.wm.obj_export(filepath=tmp + "/coated.obj", export_pbr_extensions=True)
    shutil.copy(tmp + "/coated.mtl", out + "/coated.mtl")
    shutil.rmtree(tmp)
bpy.ops.render.render(write_still=True)
