# Imports a glTF take with Blender's own importer and prints what it made as one JSON line, prefixed with
# "ADAMESH_GLTF " (Blender prints its own lines too).
# Usage: blender -b --factory-startup -noaudio --python blender_import.py -- TAKE.glb [FPS]
import json
import sys

import bpy
import numpy

# Debian 12's Blender 3.4 importer uses `numpy.bool`, which Debian 12's NumPy 1.24 no longer has (removed
# after its deprecation in 1.20; the importer fails with AttributeError). Restore the alias to the builtin,
# as NumPy < 1.24 defined it.
if "bool" not in numpy.__dict__:
    numpy.bool = bool

argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
if not argv:
    print("usage: blender -b --factory-startup -noaudio --python blender_import.py -- TAKE.glb [FPS]")
    sys.exit(2)
path = argv[0]
fps = int(argv[1]) if len(argv) > 1 else 25

bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
scene.render.fps = fps
scene.render.fps_base = 1.0
result = bpy.ops.import_scene.gltf(filepath=path)

meshes = []
for o in bpy.data.objects:
    if o.type != "MESH":
        continue
    keys = o.data.shape_keys
    meshes.append(
        {
            "name": o.name,
            "vertices": len(o.data.vertices),
            "materials": [m.name for m in o.data.materials if m],
            "shape_keys": [k.name for k in keys.key_blocks] if keys else [],
            "parent": o.parent.name if o.parent else None,
            "shape_key_action": keys.animation_data.action.name
            if keys and keys.animation_data and keys.animation_data.action
            else None,
        }
    )
actions = []
for a in bpy.data.actions:
    actions.append(
        {
            "name": a.name,
            "frame_range": list(a.frame_range),
            "fcurves": len(a.fcurves),
            "paths": sorted({f.data_path for f in a.fcurves})[:60],
            "id_root": a.id_root,
        }
    )
objects = [
    {"name": o.name, "type": o.type, "parent": o.parent.name if o.parent else None}
    for o in bpy.data.objects
]
print(
    "ADAMESH_GLTF "
    + json.dumps(
        {
            "blender": bpy.app.version_string,
            "result": sorted(result),
            "fps": scene.render.fps / scene.render.fps_base,
            "objects": objects,
            "meshes": meshes,
            "actions": actions,
        }
    )
)
