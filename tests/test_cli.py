"""The command line with bad input, as a new user gives it: each case is one line on stderr
naming the cause, exit code 1, and every existing file byte for byte as it was. Also the
help (defaults, examples, the internal option hidden), the usage line naming the command as
typed, and the streams (results on stdout, progress on stderr)."""

import hashlib
import os
import pathlib
import stat
import subprocess
import sys

import pytest

from swordblock_addon import cli

ROOT = pathlib.Path(__file__).resolve().parents[1]
PYTHON_PROG = f"{pathlib.Path(sys.executable).stem} -m swordblock_addon"


def _run(*argv, cwd=ROOT, timeout=300, python_only=False):
    """``python -m swordblock_addon ...`` (``python_only``: ``python ...``) in a subprocess,
    the checkout on PYTHONPATH: (exit code, stdout, stderr)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    module = [] if python_only else ["-m", "swordblock_addon"]
    done = subprocess.run([sys.executable, *module, *map(str, argv)], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=timeout)
    return done.returncode, done.stdout, done.stderr


def _main(capfd, *argv):
    """``cli.main`` in this process, its output read at the file descriptors (so that what
    Blender's C code prints counts too): (exit code, stdout, stderr)."""
    capfd.readouterr()
    code = cli.main([str(a) for a in argv])
    out, err = capfd.readouterr()
    return code, out, err


def _snapshot(folder):
    """Every file under ``folder``: its bytes' hash and its mode."""
    return {str(p.relative_to(folder)): (hashlib.sha256(p.read_bytes()).hexdigest(),
                                         stat.S_IMODE(p.stat().st_mode))
            for p in sorted(pathlib.Path(folder).rglob("*")) if p.is_file()}


def _one_error(code, out, err, prog, cause):
    lines = err.strip().splitlines()
    assert code == 1, (code, out, err)
    assert len(lines) == 1, err
    assert lines[0].startswith(f"{prog}: error: ") and cause in lines[0], lines[0]
    assert out == "", out


@pytest.fixture(scope="module")
def work(addon, tmp_path_factory):
    """A folder with a generated session (session.blend, 180 frames; data.npz), a text file
    and a copy of the bundled model."""
    from swordblock_addon.core.model.file import bundled_model_path
    folder = tmp_path_factory.mktemp("cli")
    assert cli.main(["sample", "--minutes", "0.1", "--out", str(folder / "session.blend"),
                     "--dataset", str(folder / "data.npz")]) == 0
    (folder / "notes.txt").write_text("hello\n")
    (folder / "model.onnx").write_bytes(pathlib.Path(bundled_model_path()).read_bytes())
    (folder / "old.blend").write_bytes((folder / "session.blend").read_bytes())
    return folder


@pytest.fixture
def read_only(work):
    """Makes paths under ``work`` read-only for the test and writable again after it."""
    made = []

    def mark(path, mode):
        path = pathlib.Path(path)
        made.append((path, stat.S_IMODE(path.stat().st_mode)))
        path.chmod(mode)
        return path
    yield mark
    for path, mode in reversed(made):
        path.chmod(mode)


# ---------------------------------------------------------------- not a .blend

@pytest.mark.parametrize("command", ["bake", "strikes"])
def test_a_file_that_is_not_a_blend(work, command):
    before = _snapshot(work)
    extra = ["--model", work / "model.onnx"] if command == "bake" else []
    code, out, err = _run(command, work / "notes.txt", *extra, "--out", work / "old.blend")
    _one_error(code, out, err, f"{PYTHON_PROG} {command}", "notes.txt could not be opened "
               "as a .blend (File format is not supported")
    assert _snapshot(work) == before


# ---------------------------------------------------------------- outputs that cannot be written

def _unwritable_outputs(work, read_only):
    """(name, --out path, cause) for a read-only file, a read-only folder and a folder."""
    ro_file = read_only(work / "old.blend", 0o444)
    ro_folder = work / "locked"
    ro_folder.mkdir(exist_ok=True)
    read_only(ro_folder, 0o555)
    return [("read-only file", ro_file, "is read-only"),
            ("read-only folder", ro_folder / "new.blend", "the folder"),
            ("a folder", work, "is a folder, not a file")]


def test_bake_and_sample_whose_blend_cannot_be_written(work, read_only, capfd):
    cases = _unwritable_outputs(work, read_only)
    before = _snapshot(work)
    for _name, out, cause in cases:
        code, o, e = _main(capfd, "bake", work / "session.blend", "--model",
                           work / "model.onnx", "--out", out)
        _one_error(code, o, e, "swordblock bake", cause)
        code, o, e = _main(capfd, "sample", "--minutes", "0.1", "--out", out)
        _one_error(code, o, e, "swordblock sample", cause)
        code, o, e = _main(capfd, "strikes", work / "session.blend", "--out", out)
        _one_error(code, o, e, "swordblock strikes", cause)
    code, o, e = _main(capfd, "sample", "--minutes", "0.1", "--dataset", work)
    _one_error(code, o, e, "swordblock sample", "--dataset")
    assert _snapshot(work) == before
    assert not (work / "locked" / "new.blend").exists()


def test_train_output_that_cannot_be_written(work, read_only, capfd):
    read_only(work / "model.onnx", 0o444)
    before = _snapshot(work)
    code, o, e = _main(capfd, "train", work / "data.npz", "--out", work / "model.onnx",
                       "--epochs", "1")
    _one_error(code, o, e, "swordblock train", "model.onnx is read-only")
    assert _snapshot(work) == before


def test_evaluate_report_and_demo_out_that_cannot_be_written(work, read_only, capfd):
    ro_folder = work / "locked"
    ro_folder.mkdir(exist_ok=True)
    read_only(ro_folder, 0o555)
    report = work / "report"
    report.mkdir(exist_ok=True)
    (report / "evaluation.json").write_text("{}")
    read_only(report / "evaluation.json", 0o444)
    before = _snapshot(work)
    evaluate = ["evaluate", work / "model.onnx", work / "data.npz", "--report"]
    for target, cause in ((work / "notes.txt", "notes.txt is a file, not a folder"),
                          (ro_folder, "the folder is read-only"),
                          (ro_folder / "new", "the folder"),
                          (report, "evaluation.json is read-only")):
        code, o, e = _main(capfd, *evaluate, target)
        _one_error(code, o, e, "swordblock evaluate", cause)
    old_demo = work / "old_demo"
    old_demo.mkdir(exist_ok=True)
    (old_demo / "model.onnx").write_text("mine")
    read_only(old_demo / "model.onnx", 0o444)
    before = _snapshot(work)
    for target, cause in ((work / "notes.txt", "notes.txt is a file, not a folder"),
                          (ro_folder, "the folder is read-only"),
                          (old_demo, "old_demo/model.onnx is read-only")):
        code, o, e = _main(capfd, "demo", "--quick", "--out", target)
        _one_error(code, o, e, "swordblock demo", cause)
    assert _snapshot(work) == before
    assert not (ro_folder / "new").exists()


# ---------------------------------------------------------------- values out of range

@pytest.mark.parametrize("argv, cause", [
    (["train", "data.npz", "--out", "old.blend", "--hidden", "-5"],
     "--hidden: must be at least 1, not -5"),
    (["train", "data.npz", "--out", "model.onnx", "--epochs", "0"],
     "--epochs: must be at least 1, not 0"),
    (["train", "data.npz", "--out", "model.onnx", "--hidden", "0"],
     "--hidden: must be at least 1, not 0"),
    (["train", "data.npz", "--out", "model.onnx", "--sets", "0"],
     "--sets: must be at least 1, not 0"),
    (["train", "data.npz", "--out", "model.onnx", "--arch", "mlp", "--sets", "4"],
     "--sets is for the direction network"),
    (["train", "data.npz", "--out", "model.onnx", "--arch", "mlp", "--levels", "2"],
     "--levels is for the direction network"),
    (["train", "data.npz", "--out", "model.onnx", "--seed", "-1"],
     "--seed: must be at least 0, not -1"),
    (["bake", "session.blend", "--model", "model.onnx", "--frames", "50-10",
      "--out", "old.blend"], "--frames: 50-10 ends before it starts"),
    (["bake", "session.blend", "--model", "model.onnx", "--frames", "5000-5010",
      "--out", "old.blend"], "--frames 5000-5010 is outside the scene's frame range 1-180"),
    (["strikes", "session.blend", "--count", "0", "--out", "old.blend"],
     "--count: must be at least 1, not 0"),
    (["sample", "--minutes", "0", "--out", "old.blend"], "--minutes: must be above 0, not 0"),
    (["sample", "--fps", "nan", "--out", "old.blend"], "--fps: must be above 0, not nan"),
    (["bench", "train", "--repeat", "0"], "--repeat: must be at least 1, not 0"),
])
def test_values_out_of_range(work, capfd, argv, cause):
    before = _snapshot(work)
    os.chdir(work)
    try:
        code, out, err = _main(capfd, *argv)
    finally:
        os.chdir(ROOT)
    _one_error(code, out, err, f"swordblock {argv[0]}", cause)
    assert _snapshot(work) == before


def test_usage_errors_from_the_shell(work):
    """A usage error is one line naming the command as typed and the option, exit 1 (not
    argparse's 2 and its usage lines); train's needs no Blender."""
    before = _snapshot(work)
    code, out, err = _run("train", "data.npz", "--out", "model.onnx", "--hidden", "-5", cwd=work)
    _one_error(code, out, err, f"{PYTHON_PROG} train", "--hidden: must be at least 1, not -5")
    code, out, err = _run("bake", "session.blend", "--model", "model.onnx", "--frames",
                          "50-10", "--out", "old.blend", cwd=work)
    _one_error(code, out, err, f"{PYTHON_PROG} bake", "--frames: 50-10 ends before it starts")
    assert _snapshot(work) == before


# ---------------------------------------------------------------- bad mocap

BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.033333
0 90 0 0 0 0 0 0 0
0 90 0 0 0 0 0 0 0
"""


@pytest.mark.parametrize("garbage, cause", [
    (("  OFFSET 0 0 0\n  CHANNELS 6", "  CHANNELS 6"), "line 4: expected OFFSET here"),
    (("Zrotation Xrotation Yrotation\n    End", "Zrotation Xrotation Yrotation\n    Wibble\n"
      "    End"), "line 10: unexpected 'Wibble'"),
    (("CHANNELS 3 Zrotation", "CHANNELS 3 Qrotation"), "line 9: unknown channel 'Qrotation'"),
    (("End Site\n    {\n      OFFSET 0 10 0", "End Site\n    {\n      0 10 0"),
     "line 12: expected OFFSET here"),
    (("0 90 0 0 0 0 0 0 0\n0 90 0 0 0 0 0 0 0", "0 90 0 0 0 0 0 0 0\n0 90 0 0 x 0 0 0 0"),
     "line 20: a frame line needs 9 finite numbers"),
])
def test_bvh_with_garbage(work, capfd, garbage, cause):
    old, new = garbage
    assert old in BVH
    path = work / "bad.bvh"
    path.write_text(BVH.replace(old, new))
    before = _snapshot(work)
    code, out, err = _main(capfd, "export", path, "--out", work / "data.npz")
    _one_error(code, out, err, "swordblock export", cause)
    assert _snapshot(work) == before


# ---------------------------------------------------------------- the command line as expected

def test_help_shows_defaults_and_examples_and_hides_the_internal_option(capsys):
    assert cli.main(["--help"]) == 0
    top = capsys.readouterr().out
    assert top.startswith("usage: swordblock ") and "COMMAND --help" in top
    expected = {"export": ["--fps", "examples:"], "sample": ["default 15", "default 0",
                                                              "default 30"],
                "strikes": ["default 10", "default 0", "default 0.015"],
                "train": ["default direction", "default 30", "default 512", "default 4", "default 2",
                          "default 0"],
                "bake": ["default: the scene's range"], "evaluate": ["--report DIR"],
                "demo": ["default 0"], "bench": ["default 5"]}
    for command, phrases in expected.items():
        assert cli.main([command, "--help"]) == 0
        text = capsys.readouterr().out
        assert text.startswith(f"usage: swordblock {command} ")
        assert f"examples:\n  swordblock {command} " in text
        for phrase in phrases:
            assert phrase in " ".join(text.split()), (command, phrase)
    assert cli.main(["train", "--help"]) == 0
    assert "stdin" not in capsys.readouterr().out


def test_runs_from_any_folder_with_results_on_stdout_and_progress_on_stderr(tmp_path):
    code, out, err = _run("sample", "--minutes", "0.1", "--dataset", "s.npz", cwd=tmp_path)
    assert code == 0, err
    assert out.strip().splitlines() == [
        "SwordBlock: a 0.1-minute session (180 frames at 30 fps, 2 strikes, seed 0); "
        "wrote s.npz (173 examples)"]
    assert "generated 180 frames" in err and "Saved" not in err + out
    code, out, err = _run("--help", cwd=tmp_path)
    assert code == 0 and out.startswith(f"usage: {PYTHON_PROG} ") and err == ""


def test_the_tests_mocap_folder_is_the_benches(addon, monkeypatch, tmp_path):
    """``SWORDBLOCK_MOCAP`` sets the mocap folder of the tests (conftest) and of the benches."""
    import conftest

    from swordblock_addon.bench import mocap_folder
    assert mocap_folder() == conftest.MOCAP
    monkeypatch.setenv("SWORDBLOCK_MOCAP", str(tmp_path))
    assert mocap_folder() == tmp_path
    code, out, err = _run("-c", "import sys; sys.path.insert(0, 'tests'); import conftest; "
                          "print(conftest.MOCAP)", python_only=True)
    assert code == 0 and out.strip() == str(tmp_path), err
