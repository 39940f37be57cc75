"""A user's own object set: pybullet_data's meshes in the bin, and one test per error."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pybullet_data
import pytest
import trimesh

from backends.pybullet import PybulletBackend
from backends.pybullet.user_objects import ObjectSetError, UserObjectSet
from bt_search.cli import main

DATA = Path(pybullet_data.getDataPath())


@pytest.fixture()
def folder(tmp_path) -> Path:
    """pybullet_data's teddy and duck (unions of convex bodies) with a manifest."""
    d = tmp_path / "meshes"
    d.mkdir()
    shutil.copy(DATA / "teddy2_VHACD_CHs.obj", d / "teddy.obj")
    shutil.copy(DATA / "duck_vhacd.obj", d / "duck.obj")
    (d / "objects.yaml").write_text(
        "default: {scale: 0.05, density: 300}\n"
        "objects:\n"
        "  teddy.obj: {scale: 0.1, mass: 0.15, split: test, friction: 0.8}\n"
    )
    return d


def test_a_folder_of_pybullet_data_meshes_loads_and_rests_in_the_bin(folder, tmp_path):
    s = UserObjectSet(folder, cache_dir=tmp_path / "cache")
    assert s.keys() == ("user/duck", "user/teddy")
    duck, teddy = s.model("user/duck"), s.model("user/teddy")
    assert teddy.split == "test" and teddy.mass == 0.15 and teddy.friction == 0.8
    assert duck.mass == pytest.approx(300 * duck.volume) and duck.friction is None
    assert 1 < len(teddy.parts) <= 12 and teddy.volume < 0.85 * teddy.hull_volume
    assert 0.05 < float(teddy.extents.max()) < 0.12  # 0.1 x its ~0.93 units
    b = PybulletBackend(object_set=s)
    try:
        heap = b.make_heap(
            ["user/duck", "user/teddy"],
            np.array([[-0.08, 0, 0.1, 0, 0, 0, 1], [0.08, 0, 0.1, 0, 0, 0, 1]]),
        )
        assert all(b.bin.contains(p[:3]) for p in heap.poses)
        assert heap.poses[:, 2].max() < 0.08  # they fell and came to rest
        gt = b.observe().ground_truth
        assert all(o.modal.sum() > 100 for o in gt.objects)
    finally:
        b.close()


def test_the_objects_command_lists_a_users_folder(folder, capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("BT_SEARCH_CACHE", str(tmp_path / "cache"))
    assert main(["objects", "--objects", str(folder), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert [r["key"] for r in d["rows"]] == ["user/duck", "user/teddy"]
    assert d["rows"][1]["split"] == "test" and d["rows"][1]["mass_kg"] == 0.15


def _write(path: Path, mesh: trimesh.Trimesh) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(path)
    return path


BOX = trimesh.creation.box(extents=(0.05, 0.04, 0.03))


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        (lambda d: (d / "a.obj").write_text("v 0 0 0\nv 1 0 0\n"), "a.obj: the mesh is empty"),
        (
            lambda d: _write(
                d / "flat.stl",
                trimesh.Trimesh([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0]], [[0, 1, 2]]),
            ),
            "flat.stl: the mesh is degenerate",
        ),
        (
            lambda d: _write(d / "big.ply", trimesh.creation.box(extents=(1.0, 0.1, 0.1))),
            "big.ply: the mesh is too big for the bin: 1 m across",
        ),
        (lambda d: (d / "junk.glb").write_bytes(b"\x00garbage"), "junk.glb: cannot read this mesh"),
        (lambda d: None, "no mesh files"),
    ],
    ids=["empty", "degenerate", "too_big", "unreadable", "no_meshes"],
)
def test_a_bad_mesh_stops_the_set_with_one_line_naming_the_file(tmp_path, make, needle):
    d = tmp_path / "set"
    d.mkdir()
    make(d)
    with pytest.raises(ObjectSetError) as e:
        UserObjectSet(d)
    assert needle in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize(
    ("manifest", "needle"),
    [
        ("objects:\n  box.obj: {colour: red}\n", "objects: box.obj: unknown key 'colour'"),
        ("objects:\n  box.obj: {split: validation}\n", "split must be train or test"),
        ("objects:\n  box.obj: {mass: -1}\n", "mass must be positive, got -1"),
        ("objects:\n  box.obj: {mass: 1, density: 2}\n", "give mass or density, not both"),
        ("objects:\n  cup.obj: {mass: 1}\n", "objects: cup.obj: no such mesh file"),
        ("default: {scale: [1, 2]}\n", "scale must be a number or [sx, sy, sz]"),
        ("objects: [box.obj\n", "not valid YAML"),
        ("things: {}\n", "unknown top-level key 'things'"),
    ],
    ids=["key", "split", "mass", "both", "missing", "scale", "yaml", "top"],
)
def test_a_bad_manifest_entry_stops_the_set_with_one_line(tmp_path, manifest, needle):
    d = tmp_path / "set"
    _write(d / "box.obj", BOX)
    (d / "objects.yaml").write_text(manifest)
    with pytest.raises(ObjectSetError) as e:
        UserObjectSet(d)
    assert str(e.value).startswith(str(d / "objects.yaml") + ": ")
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_an_open_mesh_is_repaired_and_said_so(tmp_path):
    d = tmp_path / "set"
    box = BOX.copy()
    box.update_faces(np.arange(len(box.faces)) != 0)  # a box with one triangle missing
    _write(d / "open.obj", box)
    s = UserObjectSet(d)
    assert s.notes == [f"{d / 'open.obj'}: not watertight; repaired by filling its holes"]
    assert s.model("user/open").volume == pytest.approx(0.05 * 0.04 * 0.03, rel=1e-6)


def test_a_bad_user_set_is_a_one_line_error_on_the_command_line(tmp_path, capsys):
    d = tmp_path / "set"
    _write(d / "big.ply", trimesh.creation.box(extents=(1.0, 0.1, 0.1)))
    assert main(["objects", "--objects", str(d)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"bt-search: error: --objects: {d / 'big.ply'}: ")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "scale", "note"),
    [("objects/mug.obj", 0.8, "not watertight"), ("bunny.obj", 0.05, None)],
    ids=["mug", "bunny"],
)
def test_pybullet_datas_mug_and_bunny_are_decomposed_by_coacd(tmp_path, name, scale, note):
    d = tmp_path / "set"
    d.mkdir()
    shutil.copy(DATA / name, d / Path(name).name)
    (d / "objects.yaml").write_text(f"default: {{scale: {scale}}}\n")
    s = UserObjectSet(d, cache_dir=tmp_path / "cache")
    (key,) = s.keys()
    m = s.model(key)
    assert 2 <= len(m.parts) <= 12 and m.volume < 0.9 * m.hull_volume
    assert (note is None and not s.notes) or (note is not None and note in s.notes[0])
