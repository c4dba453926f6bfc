"""The goal's held-out measurement on the shared Reallusion fighter: strikes keyed by
``strikes`` on its ParryDown clip (69 frames that step 1.2 m back, then its last pose held
for the rest of the keyed minute) are all evaluated, and the mocap's jitter is that of the
clip's own rows."""

import numpy as np
import pytest
from conftest import MOCAP, mocap_file

from swordblock_addon import cli
from swordblock_addon.core import console
from swordblock_addon.core.evaluation import evaluate as ev
from swordblock_addon.core.evaluation import metrics
from swordblock_addon.core.generate import strikes
from swordblock_addon.core.model.file import Model, bundled_model_path
from swordblock_addon.core.motion.dataset import Dataset
from swordblock_addon.core.motion.features import HISTORY

PARRY = MOCAP / "reallusion" / "RL_Avatar_Sword_ParryDown_Motion.bvh"


@pytest.fixture(scope="module")
def held_out(tmp_path_factory, addon):
    clip = mocap_file(PARRY)
    folder = tmp_path_factory.mktemp("reallusion")
    scene, keyed = folder / "parry.blend", folder / "keyed.blend"
    assert cli.main(["import", str(clip), "--out", str(scene)]) == 0
    assert cli.main(["export", str(scene), "--out", str(folder / "clip.npz")]) == 0
    assert cli.main(["strikes", str(scene), "--count", "24", "--out", str(keyed)]) == 0
    assert cli.main(["export", str(keyed), "--out", str(folder / "keyed.npz")]) == 0
    return Dataset.load(folder / "clip.npz"), Dataset.load(folder / "keyed.npz")


def test_every_keyed_strike_is_evaluated_against_the_clips_own_jitter(held_out):
    clip, keyed = held_out
    take = keyed.takes[0]
    sequence = strikes.random_sequence(24, 0)
    # the strikes are aimed where the fighter starts; the recorded fighter ends 1.2 m away
    root = take.joints[:, take.roles["left_foot"], :3, 3]
    assert np.linalg.norm(root[-1, :2] - root[0, :2]) > 1.0
    found = metrics.take_strikes(take)
    assert len(found) == 24
    assert [s["stab"] for s in found] == [s.kind == "stab" for _, s in sequence]
    np.testing.assert_allclose([s["theta"] for s in found], [s.theta for _, s in sequence])
    fig = ev.evaluate(Model.load(bundled_model_path()), keyed, report=console.quiet)
    assert fig["part"] == "whole" and fig["strikes"] == 24 and fig["note"] is None
    # the mocap's jitter: the clip's own rows (exported without the keyed minute) from the
    # first with history, by the plain formula; the held pose would give near zero
    own = clip.takes[0]
    assert own.num_frames < 80 < take.num_frames
    want = metrics.jitter(own.joints[HISTORY[-1]:, :, :3, 3], own.fps)
    assert fig["jitter_mocap"] == pytest.approx(want, rel=1e-9)
    assert metrics.jitter(take.joints[HISTORY[-1]:, :, :3, 3], take.fps) < 0.1 * want
