"""Install, enable, check, disable and uninstall a Spacewarp zip with Blender's own
extension installer, in a throwaway user profile (BLENDER_USER_RESOURCES).

Run by tests/test_scene_extension.py in its own process:
    python install_extension.py ZIP
Prints one JSON line with what it saw; exits non-zero on any failure.
"""

import json
import os
import sys

import bpy

import addon_utils

zip_path = os.path.abspath(sys.argv[1])
module = "bl_ext.user_default.spacewarp"
seen = {"user_resources": os.environ.get("BLENDER_USER_RESOURCES")}

result = bpy.ops.extensions.package_install_files(
    filepath=zip_path, repo="user_default", enable_on_install=True
)
seen["install"] = sorted(result)
seen["enabled_after_install"] = module in bpy.context.preferences.addons
if not seen["enabled_after_install"]:
    # The wheel starts with factory settings; enable explicitly if needed.
    addon_utils.enable(module, default_set=True, handle_error=lambda e: (_ for _ in ()).throw(e))
seen["enabled"] = module in bpy.context.preferences.addons
seen["operator"] = hasattr(bpy.types, "SPACEWARP_OT_check_lattice")
seen["panel"] = hasattr(bpy.types, "VIEW3D_PT_spacewarp")
mod = sys.modules.get(module)
seen["module_file"] = getattr(mod, "__file__", None)

addon_utils.disable(module, default_set=True)
seen["operator_after_disable"] = hasattr(bpy.types, "SPACEWARP_OT_check_lattice")
seen["panel_after_disable"] = hasattr(bpy.types, "VIEW3D_PT_spacewarp")

repo_index = next(
    i for i, r in enumerate(bpy.context.preferences.extensions.repos) if r.module == "user_default"
)
result = bpy.ops.extensions.package_uninstall(repo_index=repo_index, pkg_id="spacewarp")
seen["uninstall"] = sorted(result)
package_dir = os.path.dirname(seen["module_file"]) if seen["module_file"] else None
seen["package_dir_after_uninstall"] = bool(package_dir and os.path.exists(package_dir))
print("SPACEWARP_INSTALL " + json.dumps(seen))
sys.stdout.flush()
os._exit(0)  # Blender 4.5 can deadlock in its static destructors at exit
