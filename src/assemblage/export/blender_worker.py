"""The child process that builds a Blender scene from a job and saves and/or renders it.

Usage: python -m assemblage.export.blender_worker JOB.json

The job (written by `assemblage.export.blender.write_job`) holds only numbers, flags, paths and
names as JSON data, and the arrays in an `.npz`; nothing of it is run as code. Errors are one
line `error: ...` on stderr and exit status 1. Imports nothing of the project but NumPy, so a
broken Blender cannot hide behind an import error of ours.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

LIBRARY = "Library"
INSTANCES = "Assemblage instances"


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m assemblage.export.blender_worker JOB.json", file=sys.stderr)
        return 2
    try:
        job = json.loads(Path(argv[0]).read_text(encoding="utf-8"))
        if job.get("format") != "assemblage-blender-job/1":
            raise ValueError(f"{argv[0]} is not a Blender job of assemblage")
        with np.load(job["arrays"], allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
        import bpy

        build(bpy, job, arrays)
        if job.get("blend"):
            bpy.ops.wm.save_as_mainfile(filepath=job["blend"], check_existing=False, compress=False)
        if job.get("render"):
            bpy.context.scene.render.filepath = job["render"]
            bpy.ops.render.render(write_still=True)
            if not Path(job["render"]).is_file():
                raise RuntimeError("Cycles wrote no image")
    except Exception as e:  # one line for the parent, whatever Blender raised
        text = " ".join(str(e).split()) or type(e).__name__
        print(f"error: {text}", file=sys.stderr)
        return 1
    return 0


def build(bpy, job: dict, arrays: dict[str, np.ndarray]) -> None:
    """The whole scene in an empty file: library, point cloud, instancer, camera, lights."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.name = "Assemblage"
    width, height = job["size"]
    scene.render.resolution_x, scene.render.resolution_y = int(width), int(height)
    scene.render.resolution_percentage = 100
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = int(job["samples"])
    scene.cycles.use_denoising = False
    scene.view_settings.view_transform = "Standard"  # sRGB out, as POV-Ray and the previews
    scene.view_settings.look = "None"
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGB"
    scene.render.image_settings.color_depth = "8"

    material = instance_material(bpy)
    library = bpy.data.collections.new(LIBRARY)
    scene.collection.children.link(library)
    for j, name in enumerate(job["names"]):
        mesh = triangle_mesh(bpy, f"k{j:02d} {name}", arrays[f"vertices_{j}"], arrays[f"faces_{j}"])
        mesh.normals_split_custom_set_from_vertices(arrays[f"normals_{j}"].astype(float))
        mesh.materials.append(material)
        library.objects.link(bpy.data.objects.new(mesh.name, mesh))
    scene.view_layers[0].layer_collection.children[LIBRARY].exclude = True

    # The assemblage's frame is Y-up (as glTF, USD and OBJ files): one root turns it to Blender's
    # Z-up, as Blender's importers do, so .blend, .glb, .usdc and the source model line up.
    root = bpy.data.objects.new("Y up", None)
    root.rotation_euler = (math.pi / 2, 0.0, 0.0)
    scene.collection.objects.link(root)
    points = point_cloud(bpy, scene, arrays)
    points.modifiers.new(INSTANCES, "NODES").node_group = instancer_nodes(bpy, library)
    points.parent = root

    if job["model"]["present"]:
        model_collection = bpy.data.collections.new("Source model")
        scene.collection.children.link(model_collection)
        mesh = triangle_mesh(bpy, "Source model", arrays["model_vertices"], arrays["model_faces"])
        grey = bpy.data.materials.new("source model")
        grey.use_nodes = True
        bsdf = grey.node_tree.nodes["Principled BSDF"]
        bsdf.inputs["Base Color"].default_value = (*job["model"]["colour"], 1.0)
        diffuse(bsdf)
        mesh.materials.append(grey)
        obj = bpy.data.objects.new("Source model", mesh)
        obj.hide_render = not job["model"]["render"]
        obj.parent = root
        model_collection.objects.link(obj)

    camera_object(bpy, scene, job["camera"], width / height).parent = root
    lights(bpy, scene, job["light"]).parent = root


def triangle_mesh(bpy, name: str, vertices: np.ndarray, faces: np.ndarray):
    """A Blender mesh of (v, 3) vertices and (f, 3) triangles, shaded smooth."""
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", np.asarray(vertices, np.float32).reshape(-1))
    mesh.loops.add(3 * len(faces))
    mesh.loops.foreach_set("vertex_index", np.asarray(faces, np.int32).reshape(-1))
    mesh.polygons.add(len(faces))
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * len(faces), 3, dtype=np.int32))
    mesh.update()
    mesh.validate()
    mesh.shade_smooth()
    return mesh


def point_cloud(bpy, scene, arrays: dict[str, np.ndarray]):
    """The object "Assemblage": a point cloud with one point per object and its attributes."""
    n = len(arrays["kind"])
    mesh = bpy.data.meshes.new("Assemblage")
    mesh.vertices.add(n)
    mesh.vertices.foreach_set("co", arrays["position"].reshape(-1))
    for name, kind, key, values in (
        ("kind", "INT", "value", arrays["kind"]),
        ("rotation", "QUATERNION", "value", arrays["rotation"]),
        ("scale", "FLOAT", "value", arrays["scale"]),
        ("colour", "FLOAT_COLOR", "color", arrays["colour"]),
    ):
        attribute = mesh.attributes.new(name, kind, "POINT")
        if n:
            attribute.data.foreach_set(key, np.ascontiguousarray(values).reshape(-1))
    obj = bpy.data.objects.new("Assemblage", mesh)
    scene.collection.objects.link(obj)
    if n:  # a mesh of loose vertices becomes a point cloud, attributes kept
        with bpy.context.temp_override(
            active_object=obj, object=obj, selected_objects=[obj], selected_editable_objects=[obj]
        ):
            bpy.ops.object.convert(target="POINTCLOUD")
    return obj


def instancer_nodes(bpy, library):
    """Geometry nodes: an instance of library object `kind` on every point, turned and scaled."""
    group = bpy.data.node_groups.new(INSTANCES, "GeometryNodeTree")
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = group.nodes, group.links
    source = nodes.new("NodeGroupInput")
    sink = nodes.new("NodeGroupOutput")
    objects = nodes.new("GeometryNodeCollectionInfo")
    objects.inputs["Collection"].default_value = library
    objects.inputs["Separate Children"].default_value = True
    objects.inputs["Reset Children"].default_value = True
    objects.transform_space = "ORIGINAL"
    place = nodes.new("GeometryNodeInstanceOnPoints")
    place.inputs["Pick Instance"].default_value = True

    def attribute(name: str, data_type: str):
        node = nodes.new("GeometryNodeInputNamedAttribute")
        node.data_type = data_type
        node.inputs["Name"].default_value = name
        return node.outputs["Attribute"]

    links.new(source.outputs[0], place.inputs["Points"])
    links.new(objects.outputs["Instances"], place.inputs["Instance"])
    links.new(attribute("kind", "INT"), place.inputs["Instance Index"])
    links.new(attribute("rotation", "QUATERNION"), place.inputs["Rotation"])
    links.new(attribute("scale", "FLOAT"), place.inputs["Scale"])
    links.new(place.outputs["Instances"], sink.inputs[0])
    for x, node in enumerate((source, objects, place, sink)):
        node.location = (250 * x - 400, 0)
    return group


def instance_material(bpy):
    """The material of the library objects: base colour = the instancer's `colour` attribute."""
    material = bpy.data.materials.new("instance colour")
    material.use_nodes = True
    nodes = material.node_tree.nodes
    bsdf = nodes["Principled BSDF"]
    colour = nodes.new("ShaderNodeAttribute")
    colour.attribute_type = "INSTANCER"
    colour.attribute_name = "colour"
    colour.location = (-300, 200)
    material.node_tree.links.new(colour.outputs["Color"], bsdf.inputs["Base Color"])
    diffuse(bsdf)
    return material


def diffuse(bsdf) -> None:
    """A Principled BSDF as POV-Ray's `finish { diffuse 1 }`: matte, no specular highlight."""
    bsdf.inputs["Roughness"].default_value = 1.0
    bsdf.inputs["Specular IOR Level"].default_value = 0.0


def camera_object(bpy, scene, cam: dict, aspect: float):
    """The POV-Ray scene's camera: local −z looks along `forward`, +y is `up`."""
    from mathutils import Matrix

    data = bpy.data.cameras.new("Camera")
    if cam["projection"] == "orthographic":
        data.type = "ORTHO"
        data.ortho_scale = cam["ortho_scale"]
    else:
        data.type = "PERSP"
        data.sensor_fit = "VERTICAL"
        data.angle_y = math.radians(cam["fov"])
    data.clip_start = max(cam["near"], 1e-4)
    data.clip_end = max(cam["far"], data.clip_start * 2)
    obj = bpy.data.objects.new("Camera", data)
    r, u, f, p = cam["right"], cam["up"], cam["forward"], cam["position"]
    obj.matrix_world = Matrix(
        (
            (r[0], u[0], -f[0], p[0]),
            (r[1], u[1], -f[1], p[1]),
            (r[2], u[2], -f[2], p[2]),
            (0.0, 0.0, 0.0, 1.0),
        )
    )
    scene.collection.objects.link(obj)
    scene.camera = obj
    return obj


def lights(bpy, scene, light: dict):
    """The key light as a sun from its direction (returned), and POV-Ray's ambient light from
    the world (black to the camera, as POV-Ray's background)."""
    from mathutils import Vector

    data = bpy.data.lights.new("Key light", "SUN")
    data.energy = light["strength"] * math.pi  # a sun of strength π lights white as 1 (Lambert)
    data.angle = 0.0
    data.use_shadow = light["shadows"]
    obj = bpy.data.objects.new("Key light", data)
    obj.rotation_mode = "QUATERNION"
    obj.rotation_quaternion = Vector(light["direction"]).to_track_quat("-Z", "Y")
    scene.collection.objects.link(obj)
    key = obj

    world = bpy.data.worlds.new("Ambient")
    world.use_nodes = True
    nodes, links = world.node_tree.nodes, world.node_tree.links
    background = nodes["Background"]
    background.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    background.inputs["Strength"].default_value = light["ambient"]
    black = nodes.new("ShaderNodeBackground")
    black.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    path = nodes.new("ShaderNodeLightPath")
    mix = nodes.new("ShaderNodeMixShader")
    links.new(path.outputs["Is Camera Ray"], mix.inputs["Fac"])
    links.new(background.outputs["Background"], mix.inputs[1])
    links.new(black.outputs["Background"], mix.inputs[2])
    links.new(mix.outputs["Shader"], nodes["World Output"].inputs["Surface"])
    scene.world = world
    return key


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
