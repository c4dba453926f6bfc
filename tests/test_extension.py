"""The extension as a user gets it: tools/build.py builds the linux-x64 zip with Blender's own
blender_ext.py, the zip validates, and it installs, enables, registers and uninstalls in a
throwaway Blender user folder, with its SwordBlock sidebar panel.

Blender runs in a subprocess with its own bpy (this process's bpy has the package registered
directly as ``swordblock_addon`` by the ``addon`` fixture, with the same class names), with
BLENDER_USER_RESOURCES and HOME pointing into a temporary folder, so the user's real Blender
configuration is never read or written. The first run downloads the wheels into wheels/.

Training in the installed extension: the panel's TrainingJob (the installed module's) trains a
small model, writing its report with the loss curve, and the same entry (``python -m
swordblock``, its environment) evaluates it with the direction plot, on nothing but the
standard library, numpy and the wheels Blender installed (see TRAIN).
"""

import importlib.metadata
import importlib.util
import json
import os
import pathlib
import re
import subprocess
import sys
import sysconfig
import tomllib
import zipfile

import numpy
import pytest

if importlib.util.find_spec("bpy") is None:
    pytest.skip("the bpy module is not installed", allow_module_level=True)

ROOT = pathlib.Path(__file__).resolve().parents[1]
MANIFEST = ROOT / "blender_manifest.toml"
BUNDLED = ("onnxruntime", "onnx", "protobuf", "ml_dtypes", "typing_extensions",
           "matplotlib", "contourpy", "cycler", "fonttools", "kiwisolver", "packaging",
           "pillow", "pyparsing", "python_dateutil", "tzdata")
MARK = "SWORDBLOCK-TEST-RESULT "

# Runs in a fresh interpreter: argv = zip, probe script, numpy-only folder, train script,
# dataset, work folder.
INSTALL = r'''
import json, pathlib, runpy, subprocess, sys
import bpy

zip_path, probe, numpy_only, train, dataset, work = sys.argv[1:7]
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
    out["train"] = runpy.run_path(train)["run"](site[0], numpy_only, dataset, work)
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

# Run by INSTALL in Blender with the extension enabled. The installed TrainingJob starts the
# trainer as the panel does: ``python -m swordblock train ...`` with PYTHONPATH from Blender's
# sys.path. Here that sys.path is what Blender 5.0's own would hold: this process's, less the
# venv's site-packages (the standard library, bpy's script folders, the extension's
# site-packages), with numpy from the numpy-only folder; and the trainer's Python runs with -S,
# so the venv's site-packages never joins its sys.path. The same interpreter and environment
# then evaluate the model (the command line's evaluate, with its report) and run CHECK.
TRAIN = r'''
import os, pathlib, site, subprocess, sys

CHECK = """
import importlib, importlib.metadata, json, sys
package = sys.argv[1]
for name in ("cli", "core.model.train", "core.model.report", "core.evaluation.evaluate"):
    importlib.import_module(package + "." + name)
import matplotlib, matplotlib.figure, numpy, onnx, onnxruntime
from matplotlib.backends.backend_agg import FigureCanvasAgg
figure = importlib.import_module(package + ".core.evaluation.metrics").polar_figure([0.5] * 8)
FigureCanvasAgg(figure).draw()
dists = {d.metadata["Name"].lower(): str(d.locate_file("")) for d in
         importlib.metadata.distributions()}
print(json.dumps({"path": sys.path, "numpy": numpy.__version__, "dists": dists,
                  "files": sorted({getattr(m, "__file__", None) or "" for m in
                                   list(sys.modules.values())} - {""})}))
"""


def run(extension_site, numpy_only, dataset, work):
    training = sys.modules["bl_ext.user_default.swordblock.blender.training"]
    assert extension_site in sys.path   # Blender put the installed wheels on its sys.path
    work = pathlib.Path(work)
    python = work / "python-no-site"
    python.write_text(f'#!/bin/sh\nexec "{sys.executable}" -S "$@"\n')
    python.chmod(0o755)
    venv = {os.path.realpath(p) for p in site.getsitepackages() + [site.getusersitepackages()]}
    saved = sys.path[:]
    sys.path[:] = [p for p in saved if os.path.realpath(p) not in venv] + [numpy_only]
    try:
        job = training.TrainingJob(dataset, str(work / "model.onnx"), epochs=1, hidden=16,
                                   python=str(python))
        argv, env = job.command()
        job.start()
    finally:
        sys.path[:] = saved
    out = {"argv": argv, "pythonpath": env["PYTHONPATH"].split(os.pathsep),
           "venv_site": sorted(venv), "state": job.wait(timeout=400), "error": job.error,
           "final": job.final, "epochs": [r["epoch"] for r in job.records if "epoch" in r]}
    for key, args in (("evaluate", ["-m", argv[2], "evaluate", str(work / "model.onnx"), dataset,
                                    "--json", "--report", str(work / "evaluation")]),
                      ("check", ["-c", CHECK, argv[2]])):
        ran = subprocess.run([str(python)] + args, env=env, capture_output=True, text=True,
                             timeout=400)
        out[key] = [ran.returncode, ran.stdout.strip(), ran.stderr.strip()[-3000:]]
    return out
'''

PNG = b"\x89PNG\r\n\x1a\n"


def _png_size(path):
    """(width, height) of a PNG file; asserts the signature."""
    data = pathlib.Path(path).read_bytes()
    assert data[:8] == PNG, path
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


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
    train = tmp / "train.py"
    train.write_text(TRAIN)
    work = tmp / "work"
    work.mkdir()
    dataset = work / "dataset.npz"   # a tiny generated session, made with the venv's bpy
    made = subprocess.run([sys.executable, "-m", "swordblock_addon", "sample", "--minutes", "0.3",
                           "--dataset", str(dataset)], capture_output=True, text=True,
                          timeout=300, cwd=ROOT, env=_clean_env(tmp))
    assert made.returncode == 0 and dataset.is_file(), made.stdout + made.stderr
    script = tmp / "install.py"
    script.write_text(INSTALL)
    run = subprocess.run([sys.executable, str(script), str(built[0]), str(probe), str(numpy_only),
                          str(train), str(dataset), str(work)],
                         capture_output=True, text=True, timeout=900, cwd=tmp, env=_clean_env(tmp))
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
    assert set(dists) == set(BUNDLED), ("bundle exactly onnxruntime, onnx, matplotlib and what "
                                        "onnx and matplotlib import")
    for name, tags in dists.items():
        for minor in (11, 13):   # Blender 4.5 to 5.0, and 5.1 on
            assert any("py3" in p.split(".") or p == f"cp3{minor}"
                       or abi == "abi3" and int(p[3:]) <= minor
                       for p, abi in tags), (name, minor, tags)
    assert dists["fonttools"] == {("py3", "none")}   # its pure wheel, for every platform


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
    for name, tags in out["installed_wheels"].items():
        assert any("cp311" in t or "abi3" in t or t.startswith("py3-") for t in tags), name
        assert not any("cp313" in t for t in tags), name
    assert not out["after_disable_registered"] and not out["after_disable_scene"]
    assert out["uninstall"] == ["FINISHED"] and not out["after_uninstall_exists"]


def test_bundled_wheels_alone_run_onnx(installed):
    out, _tmp = installed
    code, stdout, stderr = out["probe"]
    assert code == 0, stderr
    assert json.loads(stdout.splitlines()[-1]) == [[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]]


def test_installed_extension_trains_reports_and_evaluates(installed):
    """The panel's trainer, run by the installed extension on the standard library, Blender's
    numpy (1.26.4) and the zip's wheels alone, trains a model and writes its report with the
    loss picture; the same entry evaluates it and draws the direction plot."""
    out, tmp = installed
    train, work = out["train"], tmp / "work"
    site, numpy_only = out["site"][0], str(tmp / "numpy-only")
    package_dir = str(pathlib.Path(out["repo"]) / "swordblock")
    assert train["argv"][1:4] == ["-m", "swordblock", "train"]        # the panel's entry
    assert train["pythonpath"][0] == out["repo"]
    assert site in train["pythonpath"] and numpy_only in train["pythonpath"]
    venv = train["venv_site"]

    def in_venv(path):
        real = os.path.realpath(path)
        return any(real == v or real.startswith(v + os.sep) for v in venv)

    # bpy's own script folders (Blender's, on its sys.path too) may be on the path; no other
    # part of the venv's site-packages is
    assert not [p for p in train["pythonpath"]
                if in_venv(p) and f"{os.sep}bpy{os.sep}" not in os.path.realpath(p)]
    assert train["state"] == "DONE", train["error"]
    assert train["epochs"] == [1]
    final = train["final"]
    assert final["done"] and not final["cancelled"] and final["model"] == str(work / "model.onnx")
    assert final["report_png"] == str(work / "model.loss.png")
    assert _png_size(work / "model.loss.png") == (640, 400)
    report = json.loads((work / "model.report.json").read_text())
    assert report["figures"]["hidden"] == 16 and len(report["history"]) == 1
    code, stdout, stderr = train["evaluate"]
    assert code == 0, stderr
    figures = json.loads(stdout.splitlines()[-1])
    assert figures["format"] == "swordblock-evaluation" and figures["frames"] > 0
    assert len(figures["strikes_by_direction"]) == 8
    assert sorted(p.name for p in (work / "evaluation").iterdir()) == [
        "evaluation.json", "evaluation_directions.png"]
    width, height = _png_size(work / "evaluation" / "evaluation_directions.png")
    assert width == 640 and height > 600
    # What that interpreter and environment load: only the standard library, numpy from the
    # numpy-only folder, the installed wheels and the extension itself.
    code, stdout, stderr = train["check"]
    assert code == 0, stderr
    check = json.loads(stdout)
    assert check["numpy"] == "1.26.4"
    assert not [p for p in check["path"] if p and in_venv(p)
                and f"{os.sep}bpy{os.sep}" not in os.path.realpath(p)], check["path"]
    allowed = [sysconfig.get_paths()["stdlib"], sysconfig.get_paths()["platstdlib"],
               numpy_only, site, package_dir]
    strays = [f for f in check["files"]
              if not any(f == a or f.startswith(a + os.sep) for a in allowed)]
    assert not strays, strays
    assert any(f.startswith(site + os.sep + "matplotlib" + os.sep) for f in check["files"])
    assert any(f.startswith(numpy_only + os.sep + "numpy" + os.sep) for f in check["files"])
    found = {re.sub(r"[-_.]+", "_", n): p for n, p in check["dists"].items()}
    for name in BUNDLED:
        assert found.get(name, "").startswith(site), (name, found.get(name))


def test_bundle_holds_what_onnx_and_matplotlib_require():
    """Every distribution that onnx or matplotlib requires, recursively (numpy aside), on any
    platform for Python 3.11 or 3.13, is one that the zips bundle (versions as in .venv)."""
    from packaging.requirements import Requirement

    environments = [{"python_version": v, "python_full_version": f"{v}.0", "sys_platform": sp,
                     "platform_system": ps, "os_name": os_name, "extra": ""}
                    for v in ("3.11", "3.13")
                    for sp, ps, os_name in (("linux", "Linux", "posix"),
                                            ("win32", "Windows", "nt"),
                                            ("darwin", "Darwin", "posix"))]
    seen, todo = set(), ["onnx", "matplotlib"]
    while todo:
        name = re.sub(r"[-_.]+", "_", todo.pop()).lower()
        if name in seen or name == "numpy":
            continue
        seen.add(name)
        for text in importlib.metadata.requires(name) or ():
            requirement = Requirement(text)
            if requirement.marker is None or any(requirement.marker.evaluate(e)
                                                 for e in environments):
                todo.append(requirement.name)
    assert seen <= set(BUNDLED), seen - set(BUNDLED)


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
