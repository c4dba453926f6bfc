"""Atomic writes: the old file or the whole new one, never half; a normal file mode."""

import os

import pytest

from swordblock_addon.core.files import atomic_path, write_text


def test_failed_write_leaves_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "model.onnx"
    write_text(path, "old")
    with pytest.raises(RuntimeError):
        with atomic_path(path) as tmp:
            assert tmp.endswith(".onnx") and os.path.dirname(tmp) == str(tmp_path)
            with open(tmp, "w") as f:
                f.write("half")
            raise RuntimeError("crash")
    assert path.read_text() == "old"
    assert os.listdir(tmp_path) == ["model.onnx"]


def test_new_file_has_umask_mode(tmp_path):
    old = os.umask(0o022)
    try:
        write_text(tmp_path / "a.json", "{}")
    finally:
        os.umask(old)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644


def test_save_figure_writes_a_png_atomically(tmp_path):
    from matplotlib.figure import Figure

    from swordblock_addon.core.files import save_figure
    fig = Figure(figsize=(2, 2), dpi=50)
    fig.add_subplot().plot([0, 1], [1, 0])
    path = tmp_path / "plot.png"
    save_figure(fig, path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert os.listdir(tmp_path) == ["plot.png"]

    class Broken:
        def savefig(self, tmp, format):
            with open(tmp, "wb") as f:
                f.write(b"half")
            raise RuntimeError("crash")

    with pytest.raises(RuntimeError):
        save_figure(Broken(), path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and os.listdir(tmp_path) == ["plot.png"]
