"""The GQ-CNN policies' CEM size: recorded by a checkpoint (the size its calibration was
fitted under), set over it by ``BT_SEARCH_CEM``, recorded with the models of every image
episode, and carried into a checkpoint by the episode calibration."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from bt_search.cli import main
from bt_search.learning import data as ds
from bt_search.learning import grasps
from bt_search.run import planning
from primitives.learned import gqcnn as gq
from primitives.learned.checkpoint import default_path, digests, load, save
from tests.test_calibration_loop import _episode_bench


def test_cem_sizes_parse_and_come_from_the_checkpoint():
    s = gq.CEMSettings.parse("256x3")
    assert (s.initial, s.iterations, s.label) == (256, 3, "256x3")
    assert s.recorded == {"initial": 256, "iterations": 3}
    assert gq.CEMSettings.parse(" 64X0 ").label == "64x0"
    assert gq.CEMSettings.of({}) == gq.CEMSettings() and gq.CEMSettings().label == "128x2"
    assert gq.CEMSettings.of({"cem": s.recorded}) == s
    for bad, why in (("256", "INITIALxROUNDS"), ("ax3", "INITIALxROUNDS"), ("0x3", "1-4096")):
        with pytest.raises(ValueError, match=why):
            gq.CEMSettings.parse(bad)


def test_a_checkpoints_cem_size_is_the_one_it_plans_with(tmp_path, monkeypatch):
    monkeypatch.delenv(gq.CEM_ENV, raising=False)
    ckpt = tmp_path / "gqcnn_suction.pt"
    blob = load(default_path("gqcnn-suction"), "gqcnn-suction")
    shipped = gq.load_gqcnn(default_path("gqcnn-suction"), "gqcnn-suction")
    assert shipped.cem == gq.CEMSettings.of(blob["meta"])
    meta = {**blob["meta"], "cem": {"initial": 32, "iterations": 0}}
    save(ckpt, "gqcnn-suction", blob["config"], blob["state_dict"], meta)
    it = ds.scenes(1, 3, "train", sizes=(6, 6), objects="convex")
    _, b, obs = next(it)
    try:
        o = max(obs.ground_truth.objects, key=lambda o: int(o.modal.sum()))
        plans = {}
        for name, env in (("own", None), ("set", "64x2")):
            if env:
                monkeypatch.setenv(gq.CEM_ENV, env)
            policy = gq.load_gqcnn(ckpt, "gqcnn-suction")
            g, why = policy.plan(obs.depth, obs.K, obs.T_world_camera, o.modal, o.id, seed=1)
            assert g is not None, why
            plans[name] = (policy.cem.label, len(policy.last[1]))
    finally:
        it.close()
    # 32 samples and no resampling round: at most 32 candidates scored; 64 and two rounds
    # of 48 resamples: more than 64
    assert plans["own"][0] == "32x0" and 0 < plans["own"][1] <= 32
    assert plans["set"][0] == "64x2" and plans["set"][1] > 64


def test_bt_search_cem_is_recorded_and_a_bad_one_is_one_line(monkeypatch, tmp_path, capsys):
    monkeypatch.delenv(gq.CEM_ENV, raising=False)
    assert "gqcnn-cem" not in digests()
    monkeypatch.setenv(gq.CEM_ENV, "256x3")
    assert digests()["gqcnn-cem"] == "256x3"
    monkeypatch.setenv(gq.CEM_ENV, "many")
    with pytest.raises(ValueError, match="BT_SEARCH_CEM=many: expected INITIALxROUNDS"):
        gq.load_gqcnn(default_path("gqcnn-pj"), "gqcnn-pj")
    monkeypatch.setattr(planning, "_GQCNN", {})  # not the policies this process loaded
    argv = ["run", "trees/largest_first.yaml", "--heap-size", "4", "--seed", "2",
            "--perception", "image", "--out", str(tmp_path / "r.json")]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "BT_SEARCH_CEM=many: expected INITIALxROUNDS" in err and "\n" not in err


def test_the_episode_calibration_keeps_the_cem_size_the_episodes_planned_with(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.delenv(gq.CEM_ENV, raising=False)
    ckpt = tmp_path / "gqcnn_suction.pt"
    shutil.copy(default_path("gqcnn-suction"), ckpt)
    digest = grasps._digest(ckpt)
    own = _episode_bench(tmp_path, "train", digest, n=60)
    big = _episode_bench(tmp_path, "train", digest, n=60, cem="256x3")
    capsys.readouterr()
    argv = ["train", "gqcnn-suction", "--calibrate", str(ckpt), "--episodes"]
    assert main([*argv, str(own), str(big)]) == 2
    err = capsys.readouterr().err.strip()
    assert "different CEM sizes" in err and "256x3" in err and "\n" not in err
    assert main([*argv, str(big)]) == 0
    capsys.readouterr()
    assert load(ckpt, "gqcnn-suction")["meta"]["cem"] == {"initial": 256, "iterations": 3}
    assert gq.load_gqcnn(ckpt, "gqcnn-suction").cem.label == "256x3"
    # episodes run with the checkpoint's own size keep it
    (tmp_path / "again").mkdir()
    shutil.copy(ckpt, tmp_path / "again" / ckpt.name)  # the bench reads its calibration
    again = _episode_bench(tmp_path / "again", "train", grasps._digest(ckpt), n=60)
    assert main([*argv, str(again)]) == 0
    capsys.readouterr()
    assert gq.load_gqcnn(ckpt, "gqcnn-suction").cem.label == "256x3"
    assert np.isfinite(gq.load_gqcnn(ckpt, "gqcnn-suction").calibration).all()
