"""What Blender makes of a file: run in a child process by tests/export/test_blender.py.

Usage: python -m tests.export.blender_probe FILE OUT.npz

Imports a .glb or .usdc (or opens a .blend) in an empty Blender, evaluates the scene and writes
every object instance it draws: world translation `position` (k, 3), `colour` (k, 3) — the base
colour of its material (.glb, .usdc) — and `seconds` (import or open, and evaluation). For a
.blend, `colour` is the point cloud's `colour` attribute, which its material reads (checked),
`points` the point cloud's positions, both in point order, and `model` the source model's
triangle count (negative when hidden in renders; -1 when there is none).
"""

from __future__ import annotations

import sys
import time

import numpy as np


def base_colour(material) -> tuple[tuple[float, ...], object]:
    """(constant base colour (3,), the node linked into it or None) of a material."""
    bsdf = next(n for n in material.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    socket = bsdf.inputs["Base Color"]
    linked = socket.links[0].from_node if socket.is_linked else None
    return tuple(socket.default_value)[:3], linked


def main(path: str, out: str) -> None:
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    start = time.perf_counter()
    if path.endswith(".glb"):
        bpy.ops.import_scene.gltf(filepath=path)
    elif path.endswith(".usdc"):
        bpy.ops.wm.usd_import(filepath=path)
    else:
        bpy.ops.wm.open_mainfile(filepath=path)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    positions, colours, extra = [], [], {}
    if path.endswith(".blend"):
        for instance in depsgraph.object_instances:
            if instance.is_instance:
                positions.append(tuple(instance.matrix_world.translation))
        cloud = bpy.data.objects["Assemblage"].data
        n = len(cloud.points)
        exact = np.zeros(4 * n, np.float32)
        cloud.attributes["colour"].data.foreach_get("color", exact)
        points = np.zeros(3 * n, np.float32)
        cloud.attributes["position"].data.foreach_get("vector", points)
        colours, extra["points"] = exact.reshape(-1, 4)[:, :3], points.reshape(-1, 3)
        model = bpy.data.objects.get("Source model")
        extra["model"] = np.array(
            -1 if model is None else len(model.data.polygons) * (-1 if model.hide_render else 1)
        )
        _, node = base_colour(bpy.data.materials["instance colour"])
        assert node.bl_idname == "ShaderNodeAttribute", node
        assert (node.attribute_type, node.attribute_name) == ("INSTANCER", "colour")
    else:
        for instance in depsgraph.object_instances:
            obj = instance.object
            if obj.type != "MESH" or not obj.material_slots:
                continue
            if path.endswith(".usdc") and not instance.is_instance:
                continue  # the prototypes themselves
            positions.append(tuple(instance.matrix_world.translation))
            colours.append(base_colour(obj.material_slots[0].material)[0])
    seconds = time.perf_counter() - start
    np.savez(out, position=np.array(positions), colour=np.array(colours), seconds=seconds, **extra)


if __name__ == "__main__":
    main(*sys.argv[1:3])
