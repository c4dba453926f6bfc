#!/usr/bin/env python3
"""Build the SwordBlock extension zips, one per platform, with Blender's own ``blender_ext.py``.

    .venv/bin/python tools/build.py                       # all platforms, into dist/
    .venv/bin/python tools/build.py --platform linux-x64  # one platform

Downloads the wheels that must run inside Blender (onnxruntime, onnx and matplotlib as pinned
in requirements.txt, and what onnx and matplotlib import, at the versions installed in .venv)
into ``wheels/`` for each platform and for CPython 3.11 and 3.13, skipping those already there.
Then stages ``swordblock_addon/`` and the manifest (with ``wheels`` and ``platforms`` filled in)
in a temporary folder, validates it and builds with ``--split-platforms``. The committed
``blender_manifest.toml`` is never written.
"""

import argparse
import functools
import importlib.metadata
import importlib.util
import os
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib

ROOT = pathlib.Path(__file__).resolve().parents[1]
ASSETS = ROOT / "assets"
MANIFEST = ROOT / "blender_manifest.toml"
PACKAGE = ROOT / "swordblock_addon"
WHEELS = ROOT / "wheels"

# Blender platform -> the pip platform tags to accept. Blender 4.5 and 5.x for Linux run on
# glibc 2.28 and newer, so manylinux_2_28 is the newest tag taken; pip does not expand a
# manylinux tag to older ones, so they are listed. pip expands a macosx tag itself; 14.0,
# because onnxruntime's macOS wheels need macOS 14.
PLATFORMS = {
    "linux-x64": [f"manylinux_2_{v}_x86_64" for v in range(28, 16, -1)] + ["manylinux2014_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": ["macosx_14_0_arm64"],
}
# CPython of Blender 4.2 to 5.0, and of 5.1 and newer. One zip per platform holds both; Blender
# installs only the wheels that match its own Python.
PYTHONS = ("3.11", "3.13")
# Imported inside Blender: onnxruntime needs only numpy (Blender's own); onnx needs protobuf,
# ml_dtypes and typing_extensions; matplotlib (the training report's and the evaluation's
# pictures) needs the rest (its declared requirements and theirs, numpy aside).
RUNTIME = ("onnxruntime", "onnx", "matplotlib")
DEPENDENCIES = ("protobuf", "ml_dtypes", "typing_extensions",
                "contourpy", "cycler", "fonttools", "kiwisolver", "packaging", "pillow",
                "pyparsing", "python-dateutil", "tzdata")
# Taken as their pure-Python wheel (py3-none-any), one for every platform and Python:
# fontTools' compiled modules are optional speedups (matplotlib uses it to embed fonts in PDF
# and PostScript files), and its platform wheels for both Pythons take 5 to 13.5 MB of a zip
# where the pure one takes 1.3.
PURE = ("fonttools",)
IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", ".*", "*.blend1")


def _norm(name):
    return re.sub(r"[-_.]+", "_", name).lower()


def pins():
    """[(name, version)] of the bundled distributions: requirements.txt for the runtime, the
    installed versions (resolved against the pinned numpy) for their dependencies."""
    required = {}
    for line in (ROOT / "requirements.txt").read_text().splitlines():
        m = re.match(r"\s*([A-Za-z0-9_.-]+)\s*==\s*([^\s;#]+)", line)
        if m:
            required[_norm(m.group(1))] = m.group(2)
    result = []
    for name in RUNTIME:
        if _norm(name) not in required:
            sys.exit(f"build: {name} is not pinned (name==version) in requirements.txt")
        result.append((name, required[_norm(name)]))
    for name in DEPENDENCIES:
        try:
            result.append((name, importlib.metadata.version(name)))
        except importlib.metadata.PackageNotFoundError:
            sys.exit(f"build: {name} is not installed in {sys.prefix}; run tools/venv.sh first")
    return result


def wheel_fits(filename, platform, python):
    """Whether a wheel file name suits a Blender platform and a CPython 'X.Y'."""
    if not filename.endswith(".whl"):
        return False
    parts = filename[:-len(".whl")].split("-")
    if len(parts) not in (5, 6):
        return False
    python_tags, abi_tags, platform_tags = (p.split(".") for p in parts[-3:])
    if not any(tag == "any" or _platform_fits(tag, platform) for tag in platform_tags):
        return False
    want = int(python.split(".")[1])
    for tag in python_tags:
        if tag == "py3":
            return True
        m = re.fullmatch(r"cp3(\d+)", tag)
        if m and (int(m.group(1)) == want or ("abi3" in abi_tags and int(m.group(1)) <= want)):
            return True
    return False


def _platform_fits(tag, platform):
    if platform == "windows-x64":
        return tag == "win_amd64"
    if platform == "linux-x64":
        m = re.fullmatch(r"manylinux(?:_2_(\d+)|(2014|2010|1))_x86_64", tag)
        return bool(m) and (m.group(2) is not None or int(m.group(1)) <= 28)
    if platform == "macos-arm64":
        m = re.fullmatch(r"macosx_(\d+)_(\d+)_(arm64|universal2)", tag)
        return bool(m) and int(m.group(1)) <= 14
    raise ValueError(platform)


def _find(name, version, platform, python):
    """The wheel in wheels/ for name==version that fits platform and python, or None (for a
    name in PURE only its py3-none-any wheel)."""
    prefix = f"{_norm(name)}-{version}-"
    found = sorted(p for p in WHEELS.glob("*.whl")
                   if p.name.lower().startswith(prefix) and wheel_fits(p.name, platform, python)
                   and (name not in PURE or p.name.endswith("-py3-none-any.whl")))
    return found[0] if found else None


def fetch_wheels(platforms, report=print):
    """Download the missing wheels into wheels/; return the sorted wheel paths for platforms."""
    WHEELS.mkdir(exist_ok=True)
    wanted = pins()
    chosen = set()
    for platform in platforms:
        for python in PYTHONS:
            missing = [(n, v) for n, v in wanted if _find(n, v, platform, python) is None]
            if missing:
                report(f"download {platform} cp{python.replace('.', '')}: "
                       + " ".join(f"{n}=={v}" for n, v in missing))
                _download(missing, platform, python)
            for name, version in wanted:
                path = _find(name, version, platform, python)
                if path is None:
                    sys.exit(f"build: no {name} {version} wheel fits {platform}, Python {python}")
                chosen.add(path)
    return sorted(chosen)


def _download(requirements, platform, python):
    """pip download into a private folder, then move the wheels into wheels/ (so that a build
    running beside this one never sees a half-written wheel). PURE names are asked for as
    pure-Python wheels."""
    for pure in (False, True):
        wanted = [(n, v) for n, v in requirements if (n in PURE) == pure]
        if not wanted:
            continue
        with tempfile.TemporaryDirectory(dir=WHEELS, prefix=".download-") as tmp:
            command = [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps",
                       "--only-binary=:all:", "--python-version", python, "--dest", tmp]
            if pure:
                command += ["--implementation", "py", "--abi", "none", "--platform", "any"]
            else:
                command += ["--implementation", "cp"]
                for tag in PLATFORMS[platform]:
                    command += ["--platform", tag]
            command += [f"{n}=={v}" for n, v in wanted]
            if subprocess.run(command).returncode != 0:
                sys.exit(f"build: pip could not download the wheels for {platform}, "
                         f"Python {python}")
            for wheel in pathlib.Path(tmp).glob("*.whl"):
                os.replace(wheel, WHEELS / wheel.name)


def blender_ext():
    """Path of blender_ext.py inside the installed bpy package (bpy is not imported)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        sys.exit("build: the bpy module is not installed; run tools/venv.sh, then use "
                 ".venv/bin/python")
    bpy_dir = pathlib.Path(list(spec.submodule_search_locations)[0])
    found = sorted(bpy_dir.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        sys.exit(f"build: blender_ext.py not found under {bpy_dir}")
    return found[-1]


def staged_manifest(text, wheels, platforms):
    """The manifest text with ``platforms`` and ``wheels`` added before its first table."""
    committed = tomllib.loads(text)
    for key in ("wheels", "platforms"):
        if committed.get(key):
            sys.exit(f"build: the committed manifest must not list {key}; the build adds them")
    lines = ["platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]",
             "wheels = ["] + [f'    "./wheels/{w.name}",' for w in wheels] + ["]", ""]
    m = re.search(r"^\[", text, flags=re.M)
    at = m.start() if m else len(text)
    staged = text[:at] + "\n".join(lines) + "\n" + text[at:]
    parsed = tomllib.loads(staged)
    assert parsed["platforms"] == list(platforms) and len(parsed["wheels"]) == len(wheels)
    return staged


def stage(folder, wheels, platforms):
    """Copy the package, the repository's assets/ (into the package, where the add-on finds
    the bundled model), the wheels and the filled-in manifest into folder."""
    shutil.copytree(PACKAGE, folder, ignore=IGNORE)
    shutil.copytree(ASSETS, folder / "assets", ignore=IGNORE)
    (folder / "wheels").mkdir()
    for wheel in wheels:
        target = folder / "wheels" / wheel.name
        try:
            os.link(wheel, target)
        except OSError:
            shutil.copy2(wheel, target)
    (folder / "blender_manifest.toml").write_text(
        staged_manifest(MANIFEST.read_text(), wheels, platforms))


def run_blender_ext(*args):
    """Run blender_ext.py with args; exit with its output if it fails."""
    result = subprocess.run([sys.executable, str(blender_ext()), *args],
                            capture_output=True, text=True)
    if result.returncode != 0:
        sys.exit(f"build: blender_ext.py {args[0]} failed:\n{result.stdout}{result.stderr}")
    return result.stdout


def build(platforms, output_dir, report=print):
    """Build one zip per platform into output_dir; return their paths."""
    wheels = fetch_wheels(platforms, report=report)
    manifest = tomllib.loads(MANIFEST.read_text())
    output_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="swordblock-build-") as tmp:
        folder = pathlib.Path(tmp) / manifest["id"]
        stage(folder, wheels, platforms)
        run_blender_ext("validate", str(folder))
        run_blender_ext("build", "--source-dir", str(folder), "--output-dir", str(output_dir),
                        "--split-platforms")
    zips = [output_dir / f"{manifest['id']}-{manifest['version']}-{p.replace('-', '_')}.zip"
            for p in platforms]
    for path in zips:
        if not path.is_file():
            sys.exit(f"build: blender_ext.py did not write {path}")
    return zips


def main(argv=None):
    venv_python = ROOT / ".venv" / "bin" / "python"
    if importlib.util.find_spec("bpy") is None and venv_python.is_file() \
            and pathlib.Path(sys.prefix).resolve() != venv_python.parents[1].resolve():
        rest = sys.argv[1:] if argv is None else argv
        os.execv(venv_python, [str(venv_python), __file__, *rest])
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--platform", action="append", choices=sorted(PLATFORMS),
                        help="build only this platform (repeatable; default: all)")
    parser.add_argument("--output-dir", type=pathlib.Path, default=ROOT / "dist",
                        help="where the zips go (default: dist/)")
    args = parser.parse_args(argv)
    platforms = args.platform or list(PLATFORMS)
    to_stderr = functools.partial(print, file=sys.stderr)
    for path in build(platforms, args.output_dir.resolve(), report=to_stderr):
        print(f"{path} ({path.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
