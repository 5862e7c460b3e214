"""Imports a .glb in headless Blender and prints what came in, for tests/export.rs.

Run: blender -b --factory-startup --python tests/blender/check_gltf.py -- FILE.glb
Prints one line `meshes=N skinned=N armatures=N actions=N frames=A..B` (or raises).

Debian's Blender 3.4 glTF importer uses `numpy.bool`, gone in numpy 1.24: the shim puts it back.
"""
import sys

import numpy

if not hasattr(numpy, "bool"):
    numpy.bool = bool

import bpy  # noqa: E402

path = sys.argv[sys.argv.index("--") + 1]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=path)
meshes = [o for o in bpy.data.objects if o.type == "MESH"]
skinned = [o for o in meshes if any(m.type == "ARMATURE" for m in o.modifiers)]
arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
acts = list(bpy.data.actions)
lo, hi = (acts[0].frame_range if acts else (0, 0))
print(f"meshes={len(meshes)} skinned={len(skinned)} armatures={len(arms)} actions={len(acts)} "
      f"frames={int(lo)}..{int(hi)}")
