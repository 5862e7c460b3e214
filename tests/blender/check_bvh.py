"""Imports a BVH in headless Blender and prints what came in, for tests/export.rs.

Run: blender -b --factory-startup --python tests/blender/check_bvh.py -- FILE.bvh
Prints one line `armatures=N bones=N actions=N frames=A..B fps=F` (or raises).

Debian's Blender 3.4 importer opens BVH files with mode 'rU', which Python 3.11 refuses:
the shim maps it to 'r' (universal newlines are the default).
"""
import builtins
import sys

_open = builtins.open


def _open_without_u(file, mode="r", *args, **kwargs):
    if isinstance(mode, str) and "U" in mode:
        mode = mode.replace("U", "") or "r"
    return _open(file, mode, *args, **kwargs)


builtins.open = _open_without_u

import bpy  # noqa: E402

path = sys.argv[sys.argv.index("--") + 1]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_anim.bvh(filepath=path, global_scale=0.001, update_scene_fps=True,
                        update_scene_duration=True)
arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
bones = sum(len(a.data.bones) for a in arms)
acts = list(bpy.data.actions)
lo, hi = (acts[0].frame_range if acts else (0, 0))
names = ",".join(sorted(b.name for a in arms for b in a.data.bones))
print(f"armatures={len(arms)} bones={bones} actions={len(acts)} frames={int(lo)}..{int(hi)} "
      f"fps={bpy.context.scene.render.fps} names={names}")
