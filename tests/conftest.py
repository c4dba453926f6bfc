"""Shared fixtures: a fresh empty Blender scene per Blender test, the add-on registered once,
and the shared mocap folder (tests skip with a reason when it is absent).

The mocap folder is ``SWORDBLOCK_MOCAP``, default ``../shared/mocap`` beside the checkout:
the rule of ``swordblock_addon.bench.mocap_folder``, repeated here because that module
imports bpy and the core tests run without it (``tests/test_cli.py`` checks the two agree)."""

import os
import pathlib

import pytest

MOCAP = pathlib.Path(os.environ.get("SWORDBLOCK_MOCAP")
                     or pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "mocap")
CMU = MOCAP / "cmu_02_07_swordplay.bvh"
BANDAI = MOCAP / "bandai_slash_normal_001.bvh"


def mocap_file(path):
    """The path of a shared mocap file, or skip the test saying why."""
    if not path.is_file():
        pytest.skip(f"shared mocap {path.name} not found in {MOCAP} (a fresh clone has no "
                    "../shared; set SWORDBLOCK_MOCAP)")
    return path


@pytest.fixture(scope="session")
def addon():
    """The add-on, registered in the PyPI bpy module for the whole session."""
    pytest.importorskip("bpy")
    import swordblock_addon
    swordblock_addon.register()
    yield swordblock_addon
    swordblock_addon.unregister()


@pytest.fixture
def scene(addon):
    """A fresh empty scene with the add-on registered."""
    import bpy
    bpy.ops.wm.read_homefile(use_empty=True)
    yield bpy.context.scene
    bpy.ops.wm.read_homefile(use_empty=True)


@pytest.fixture
def cmu_bvh():
    return mocap_file(CMU)


@pytest.fixture
def bandai_bvh():
    return mocap_file(BANDAI)


os.environ.setdefault("OMP_NUM_THREADS", "2")
