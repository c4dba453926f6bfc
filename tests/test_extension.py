"""The extension as a user gets it: tools/build.py builds the linux-x64 zip with Blender's own
blender_ext.py, the zip validates, and it installs, enables, registers and uninstalls in a
throwaway Blender user folder, with its SwordBlock sidebar panel.

Blender runs in a subprocess with its own bpy (this process's bpy has the package registered
directly as ``swordblock_addon`` by the ``addon`` fixture, with the same class names), with
BLENDER_USER_RESOURCES and HOME pointing into a temporary folder, so the user's real Blender
configuration is never read or written. The first run downloads the wheels into wheels/.
"""

import importlib.util
import json
import os
import pathlib
import subprocess
import sys
import tomllib
import zipfile

import numpy
import pytest

if importlib.util.find_spec("bpy") is None:
    pytest.skip("the bpy module is not installed", allow_module_level=True)

ROOT = pathlib.Path(__file__).resolve().parents[1]
MANIFEST = ROOT / "blender_manifest.toml"
BUNDLED = ("onnxruntime", "onnx", "protobuf", "ml_dtypes", "typing_extensions")
MARK = "SWORDBLOCK-TEST-RESULT "

# Runs in a fresh interpreter: argv = zip, probe script, numpy-only folder.
INSTALL = r'''
import json, pathlib, subprocess, sys
import bpy

zip_path, probe, numpy_only = sys.argv[1:4]
out = {"user": bpy.utils.resource_path("USER")}
repos = list(bpy.context.preferences.extensions.repos)
index = next(i for i, r in enumerate(repos) if r.module == "user_default")
repo = pathlib.Path(repos[index].directory)
out["repo"] = str(repo)
out["install"] = sorted(bpy.ops.extensions.package_install_files(
    filepath=zip_path, repo="user_default", enable_on_install=True))
module = "bl_ext.user_default.swordblock"
out["enabled"] = module in {a.module for a in bpy.context.preferences.addons}
package = sys.modules.get(module)
out["package_file"] = getattr(package, "__file__", None)
blender = sys.modules.get(module + ".blender")
classes = [cls for m in blender.MODULES for cls in m.CLASSES] if blender else []
out["classes"] = [c.__name__ for c in classes]
out["not_registered"] = [c.__name__ for c in classes if not c.is_registered]
out["panels"] = sorted(n for n in dir(bpy.types) if n.startswith("SWORDBLOCK_PT_"))
main = getattr(bpy.types, "SWORDBLOCK_PT_main", None)
out["main_panel"] = [getattr(main, key, None)
                     for key in ("bl_space_type", "bl_region_type", "bl_category")]
settings = getattr(bpy.context.scene, "swordblock", None)
out["scene_settings"] = type(settings).__name__ if settings is not None else None
site = [p for p in sys.path if p.startswith(out["user"]) and p.endswith("site-packages")]
out["site"] = site
installed = {}
for info in sorted(pathlib.Path(site[0]).glob("*.dist-info")) if site else ():
    tags = [l.split(":", 1)[1].strip() for l in (info / "WHEEL").read_text().splitlines()
            if l.startswith("Tag:")]
    installed[info.name.split("-")[0].lower()] = tags
out["installed_wheels"] = installed
if site:
    run = subprocess.run([sys.executable, "-I", "-S", probe, site[0], numpy_only],
                         capture_output=True, text=True, timeout=300)
    out["probe"] = [run.returncode, run.stdout.strip()[-2000:], run.stderr.strip()[-2000:]]
bpy.ops.preferences.addon_disable(module=module)
out["after_disable_registered"] = [c.__name__ for c in classes if c.is_registered]
out["after_disable_scene"] = hasattr(bpy.types.Scene, "swordblock")
out["uninstall"] = sorted(bpy.ops.extensions.package_uninstall(
    repo_index=index, pkg_id="swordblock"))
out["after_uninstall_exists"] = (repo / "swordblock").exists()
print("''' + MARK + r'''" + json.dumps(out), flush=True)
'''

# Runs with -I -S on only the wheels Blender installed and numpy (which Blender ships).
PROBE = r'''
import sys
sys.path[:0] = sys.argv[1:3]
import numpy as np
import onnx
import onnxruntime
from onnx import TensorProto, checker, helper, numpy_helper
assert onnx.__file__.startswith(sys.argv[1]) and onnxruntime.__file__.startswith(sys.argv[1])
x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [None, 3])
y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [None, 3])
w = numpy_helper.from_array(np.diag([1.0, 2.0, 3.0]).astype(np.float32), "w")
graph = helper.make_graph([helper.make_node("MatMul", ["x", "w"], ["y"])], "g", [x], [y], [w])
model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
model.metadata_props.add(key="layout", value="{}")
checker.check_model(model)
session = onnxruntime.InferenceSession(model.SerializeToString(),
                                       providers=["CPUExecutionProvider"])
print(session.run(None, {"x": np.ones((2, 3), np.float32)})[0].tolist())
'''


def _blender_ext():
    spec = importlib.util.find_spec("bpy")
    found = sorted(pathlib.Path(list(spec.submodule_search_locations)[0]).glob(
        "*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    assert found, "blender_ext.py not found in the bpy package"
    return found[-1]


def _clean_env(tmp):
    """An environment whose Blender user folder and home are inside tmp."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("BLENDER_", "PYTHON"))}
    env.update(BLENDER_USER_RESOURCES=str(tmp / "blender-user"), HOME=str(tmp / "home"))
    (tmp / "home").mkdir(exist_ok=True)
    return env


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """(zip path, committed manifest bytes before the build) for linux-x64."""
    out = tmp_path_factory.mktemp("dist")
    before = MANIFEST.read_bytes()
    command = [sys.executable, str(ROOT / "tools" / "build.py"), "--platform", "linux-x64",
               "--output-dir", str(out)]
    run = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stdout + run.stderr
    zips = sorted(out.glob("*.zip"))
    assert [z.name for z in zips] == ["swordblock-0.1.0-linux_x64.zip"]
    assert str(zips[0]) in run.stdout
    return zips[0], before


@pytest.fixture(scope="module")
def installed(built, tmp_path_factory):
    """What a fresh Blender saw when it installed, enabled, disabled and uninstalled the zip."""
    tmp = tmp_path_factory.mktemp("blender")
    numpy_only = tmp / "numpy-only"
    numpy_only.mkdir()
    site = pathlib.Path(numpy.__file__).parents[1]
    for name in ("numpy", "numpy.libs"):
        if (site / name).exists():
            (numpy_only / name).symlink_to(site / name)
    probe = tmp / "probe.py"
    probe.write_text(PROBE)
    script = tmp / "install.py"
    script.write_text(INSTALL)
    run = subprocess.run([sys.executable, str(script), str(built[0]), str(probe), str(numpy_only)],
                         capture_output=True, text=True, timeout=600, cwd=tmp, env=_clean_env(tmp))
    lines = [l for l in run.stdout.splitlines() if l.startswith(MARK)]
    assert run.returncode == 0 and lines, run.stdout[-4000:] + run.stderr[-4000:]
    return json.loads(lines[-1][len(MARK):]), tmp


def test_committed_manifest():
    manifest = tomllib.loads(MANIFEST.read_text())
    assert manifest["schema_version"] == "1.0.0"
    assert manifest["id"] == "swordblock" and manifest["name"] == "SwordBlock"
    assert manifest["type"] == "add-on" and manifest["version"] == "0.1.0"
    assert manifest["blender_version_min"] == "4.5.0"
    assert manifest["license"] == ["SPDX:GPL-3.0-or-later"]
    assert "files" in manifest["permissions"]
    assert not manifest.get("wheels") and not manifest.get("platforms")


def test_zip_validates_and_holds_package_and_wheels(built):
    path, before = built
    assert MANIFEST.read_bytes() == before, "the build changed the committed manifest"
    run = subprocess.run([sys.executable, str(_blender_ext()), "validate", str(path)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    with zipfile.ZipFile(path) as archive:
        names = archive.namelist()
        manifest = tomllib.loads(archive.read("blender_manifest.toml").decode())
    assert "__init__.py" in names and "core/motion/take.py" in names
    assert "blender/setup/props.py" in names
    assert "assets/model.onnx" in names          # the bundled model, where the add-on looks
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
    wheels = sorted(n for n in names if n.endswith(".whl"))
    assert sorted(w.removeprefix("./") for w in manifest["wheels"]) == wheels
    assert manifest["platforms"] == ["linux-x64"]
    assert manifest["version"] == tomllib.loads(MANIFEST.read_text())["version"]
    dists = {}
    for wheel in wheels:
        name, _version, python, abi, platform = pathlib.Path(wheel).stem.split("-")
        assert platform == "any" or "x86_64" in platform and "linux" in platform, wheel
        dists.setdefault(name.lower(), set()).add((python, abi))
    assert set(dists) == set(BUNDLED), "bundle exactly onnxruntime, onnx and what onnx imports"
    for name, tags in dists.items():
        for minor in (11, 13):   # Blender 4.5 to 5.0, and 5.1 on
            assert any(p in ("py3", f"cp3{minor}") or abi == "abi3" and int(p[3:]) <= minor
                       for p, abi in tags), (name, minor, tags)


def test_install_enable_register_uninstall(installed):
    out, tmp = installed
    user = tmp / "blender-user"
    assert pathlib.Path(out["user"]) == user and out["repo"].startswith(str(user))
    assert out["install"] == ["FINISHED"] and out["enabled"]
    assert out["package_file"].startswith(out["repo"])
    assert out["classes"] and not out["not_registered"]
    assert "SWORDBLOCK_PT_main" in out["panels"]
    assert out["main_panel"] == ["VIEW_3D", "UI", "SwordBlock"]   # the 3D viewport's sidebar tab
    assert out["scene_settings"] == "SWORDBLOCK_PG_settings"
    # Blender installed the wheels for its own Python (3.11) only, on its sys.path.
    assert out["site"] and set(out["installed_wheels"]) >= set(BUNDLED)
    assert all("cp311" in t or "abi3" in t or "py3" in t
               for tags in out["installed_wheels"].values() for t in tags)
    assert not out["after_disable_registered"] and not out["after_disable_scene"]
    assert out["uninstall"] == ["FINISHED"] and not out["after_uninstall_exists"]


def test_bundled_wheels_alone_run_onnx(installed):
    out, _tmp = installed
    code, stdout, stderr = out["probe"]
    assert code == 0, stderr
    assert json.loads(stdout.splitlines()[-1]) == [[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]]


def test_wheel_selection_rules():
    """Hand-picked wheel names: which Blender platform and Python each one suits."""
    spec = importlib.util.spec_from_file_location("swordblock_build", ROOT / "tools" / "build.py")
    build = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(build)
    fits = build.wheel_fits
    onnx_abi3 = "onnx-1.23.2-cp312-abi3-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl"
    assert fits(onnx_abi3, "linux-x64", "3.13") and not fits(onnx_abi3, "linux-x64", "3.11")
    assert fits("protobuf-7.37.0-cp310-abi3-manylinux2014_x86_64.whl", "linux-x64", "3.11")
    assert not fits("x-1.0-cp311-cp311-manylinux_2_34_x86_64.whl", "linux-x64", "3.11")  # glibc
    assert not fits("x-1.0-cp311-cp311-manylinux_2_28_aarch64.whl", "linux-x64", "3.11")
    assert not fits("x-1.0-cp313-cp313-win_amd64.whl", "windows-x64", "3.11")
    assert not fits("x-1.0-cp311-cp311-win32.whl", "windows-x64", "3.11")
    assert fits("x-1.0-cp311-cp311-macosx_10_9_universal2.whl", "macos-arm64", "3.11")
    assert fits("x-1.0-cp313-cp313-macosx_14_0_arm64.whl", "macos-arm64", "3.13")
    assert not fits("x-1.0-cp313-cp313-macosx_15_0_arm64.whl", "macos-arm64", "3.13")
    assert not fits("x-1.0-cp311-cp311-macosx_11_0_x86_64.whl", "macos-arm64", "3.11")
    assert all(fits("typing_extensions-4.16.0-py3-none-any.whl", p, v)
               for p in ("linux-x64", "windows-x64", "macos-arm64") for v in ("3.11", "3.13"))
