"""Wedge planning without running anything: --param specs, expansion, variant ids, resolved scenes, the report's
files, and bad input (one line, exit 2, nothing written)."""

import csv
import hashlib
import importlib.util
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import crushfx
from crushfx.config import load_config
from crushfx.wedge import report, tomlw
from crushfx.wedge.__main__ import main
from crushfx.wedge.spec import Mode, SpecError, expand, key_type, parse_param
from crushfx.wedge.variant import _resolved_dict, is_complete, place, resolve

ROOT = Path(__file__).resolve().parent.parent
CAN = ROOT / "configs" / "can_crush.toml"


def test_list_and_ranges():
    assert parse_param("springs.stiffness=[40, 80, 120]", Mode.PRODUCT).values == (40, 80, 120)
    lin = parse_param("plasticity.yield_strain=0.01:0.03:5", Mode.PRODUCT).values
    np.testing.assert_allclose(lin, [0.01, 0.015, 0.02, 0.025, 0.03], rtol=1e-12)
    log = parse_param("springs.stiffness=log:10:1000:3", Mode.PRODUCT).values
    np.testing.assert_allclose(log, [10.0, 100.0, 1000.0], rtol=1e-12)
    assert all(isinstance(v, float) for v in lin + log)  # a float key stays float even from integer ends


def test_integer_keys_get_integers():
    assert key_type("springs.bending_rings") is int and key_type("walls.1.friction") is float
    assert key_type("springs.nope") is None
    p = parse_param("solver.substeps=log:10:40:4", Mode.PRODUCT)
    assert p.values == (10, 16, 25, 40) and all(type(v) is int for v in p.values)
    assert parse_param("springs.bending_rings=1:3:5", Mode.PRODUCT).values == (1, 2, 3)  # rounded, duplicates dropped
    drawn = expand([parse_param("springs.bending_rings=1:3", Mode.RANDOM)], Mode.RANDOM, samples=50)
    assert {r["springs.bending_rings"] for r in drawn} == {1, 2, 3}


def test_product_zip_random():
    a, b = parse_param("a.x=[1, 2]", Mode.PRODUCT), parse_param("a.y=[10, 20, 30]", Mode.PRODUCT)
    rows = expand([a, b], Mode.PRODUCT)
    assert rows == [{"a.x": x, "a.y": y} for x in (1, 2) for y in (10, 20, 30)]
    with pytest.raises(SpecError, match="same number of values"):
        expand([a, b], Mode.ZIP)
    assert expand([a, parse_param("a.y=[5, 6]", Mode.ZIP)], Mode.ZIP) == [{"a.x": 1, "a.y": 5}, {"a.x": 2, "a.y": 6}]
    s, k = parse_param("springs.stiffness=log:10:1000", Mode.RANDOM), parse_param("springs.damping=0:1", Mode.RANDOM)
    r1 = expand([s, k], Mode.RANDOM, samples=200, seed=3)
    r2 = expand([k, s], Mode.RANDOM, samples=200, seed=3)  # each key has its own stream: order does not matter
    assert [(r["springs.stiffness"], r["springs.damping"]) for r in r1] == \
        [(r["springs.stiffness"], r["springs.damping"]) for r in r2]
    st = np.array([r["springs.stiffness"] for r in r1])
    assert st.min() >= 10 and st.max() <= 1000
    assert 0.3 < np.mean(np.log10(st) < 2.0) < 0.7  # log-uniform: about half the draws below the geometric middle
    assert expand([s, k], Mode.RANDOM, samples=200, seed=4) != r1


@pytest.mark.parametrize("text, mode, words", [
    ("springs.stiffness", Mode.PRODUCT, "expected KEY=SPEC"),
    ("springs.stiffness=1:2", Mode.PRODUCT, "start:stop:count"),
    ("springs.stiffness=1:2:3", Mode.RANDOM, "has no count"),
    ("springs.stiffness=log:0:2:3", Mode.PRODUCT, "> 0"),
    ("springs.stiffness=a:2:3", Mode.PRODUCT, "start must be a number"),
    ("springs.stiffness=1:2:0", Mode.PRODUCT, "count must be an integer >= 1"),
    ("springs.stiffness=[]", Mode.PRODUCT, "empty"),
    ("springs.stiffness=[1, 2", Mode.PRODUCT, "not a TOML list"),
])
def test_bad_specs_name_the_param(text, mode, words):
    with pytest.raises(SpecError, match="--param") as err:
        parse_param(text, mode)
    assert words in str(err.value)


def test_a_varied_frame_count_is_each_variants_own_and_the_backend_is_part_of_the_id():
    """render.frames in a --param runs each variant its own frames (every variant ran the scene's); a GPU run is
    not the CPU's result (the CPU's ids stay as they were)."""
    rows = expand([parse_param("render.frames=[2, 3]", Mode.PRODUCT)], Mode.PRODUCT)
    variants, _ = resolve(CAN, [], rows, {"render.frames": "render.frames=[2, 3]"}, None, None)
    assert [v.frames for v in variants] == [2, 3]
    one = [{"springs.stiffness": 60}]
    cpu, _ = resolve(CAN, [], one, {}, 4, None)
    gpu, _ = resolve(CAN, [], one, {}, 4, None, arch="gpu")
    old = {"scene": _resolved_dict(load_config(CAN, ["springs.stiffness=60"])), "frames": 4, "export": None}
    assert cpu[0].id == hashlib.sha256(json.dumps(old, sort_keys=True).encode()).hexdigest()[:12]  # the old hash
    assert gpu[0].id != cpu[0].id and cpu[0].frames == gpu[0].frames == 4


def test_log_ranges_are_the_values_a_user_reads():
    """geomspace's last bits (0.020000000000000004) are not written into the variants' scenes and the csv."""
    assert parse_param("solver.dt=log:0.005:0.04:4", Mode.PRODUCT).values == (0.005, 0.01, 0.02, 0.04)


def test_a_failed_rerun_of_a_complete_variant_leaves_it_failed(tmp_path):
    """--force, then a failure: the variant's folder was kept beside failed/<id>, and wedge.csv said ok."""
    (tmp_path / "abc" / "metrics.json").parent.mkdir()
    (tmp_path / "abc" / "metrics.json").write_text("{}")
    (tmp_path / ".tmp-abc").mkdir()
    assert place(tmp_path / ".tmp-abc", tmp_path, "abc", ok=False) == tmp_path / "failed" / "abc"
    assert not is_complete(tmp_path, "abc") and not (tmp_path / "abc").exists()


def test_ids_ignore_order_and_scenes_resolve():
    a = [parse_param("springs.stiffness=[40, 80]", Mode.PRODUCT), parse_param("plasticity.yield_strain=[0.01, 0.03]",
                                                                                   Mode.PRODUCT)]
    texts = {p.key: p.text for p in a}
    v1, frames = resolve(CAN, [], expand(a, Mode.PRODUCT), texts, None, None)
    v2, _ = resolve(CAN, [], expand(a[::-1], Mode.PRODUCT), texts, None, None)
    assert frames == crushfx.load_config(CAN).render.frames
    assert {v.id for v in v1} == {v.id for v in v2} and len({v.id for v in v1}) == 4
    v3, _ = resolve(CAN, [], expand(a, Mode.PRODUCT), texts, 5, None)  # another frame count: other variants
    assert not {v.id for v in v1} & {v.id for v in v3}
    for v in v1:  # the resolved scene is the scene with the overrides, key for key
        assert crushfx.load_config(tomllib.loads(v.scene_toml)) == crushfx.load_config(CAN, list(v.overrides))
        assert crushfx.load_config(tomllib.loads(v.scene_toml)).springs.stiffness == v.params["springs.stiffness"]
    dup, _ = resolve(CAN, [], [{"springs.stiffness": 60}, {"springs.stiffness": 60.0}], {}, None, None)
    assert len(dup) == 1  # the same config twice is one variant


def test_toml_writer_round_trips_every_scene():
    for path in sorted((ROOT / "configs").glob("*.toml")):
        cfg = crushfx.load_config(path)
        assert crushfx.load_config(tomllib.loads(tomlw.dumps(cfg.to_dict()))) == cfg, path.name
    assert tomlw.value(1e-5) == "1e-05" and tomllib.loads("v = " + tomlw.value(1e-5))["v"] == 1e-5
    assert tomlw.value(2.0) == "2.0" and tomlw.value('a"b') == '"a\\"b"'


@pytest.mark.parametrize("extra, words", [
    (["--param", "springs.stifness=[1, 2]"], "--param springs.stifness=[1, 2]"),
    (["--param", "springs.stiffness=[-1, 2]"], "springs.stiffness: must be >= 0"),
    (["--param", "springs.stiffness=1:2"], "start:stop:count"),
    (["--param", "springs.stiffness=[1, 2]", "--mode", "random"], "--samples"),
    (["--param", "springs.stiffness=[1, 2]", "--seed", "3"], "--seed: only with --mode random (the mode is product)"),
    (["--param", "springs.stiffness=[1, 2]", "--workers", "0"], "--workers: must be >= 1"),
    (["--param", "springs.stiffness=[1, 2]", "--threads", "100000"], "--threads: must be an integer from 1 to 256"),
    (["--param", "springs.stiffness=[1, 2]", "--address", "auto"], "--address: only with --engine ray"),
    (["--param", "springs.stiffness=[1]", "--set", "render.width=3"], "render.width"),
    (["--param", "springs.stiffness=[1]", "--set", "render.width=161"], "render.width: 161 is odd"),  # video.mp4
    (["--param", "render.height=[90, 91]"], "the variant render.height=91: render.height: 91 is odd"),
    # what main.py refuses before it runs, refused before any variant runs (each used to fail twice, then exit 1)
    (["--param", "body.mesh=['/nonexistent/can.obj']"], "/nonexistent/can.obj: mesh file not found"),
    (["--param", "springs.stiffness=[1]", "--set", "body.params.segments=2"], "primitive 'can': unknown parameter"),
    (["--param", "springs.stiffness=[1]", "--set", "fracture.enabled=true", "--export-format", "pc2"],
     "a point cache needs a fixed vertex count"),
    (["--param", "springs.stiffness=[1]", "--engine", "ray", "--address", "127.0.0.1:1"],
     "nothing answers at 127.0.0.1:1"),
    (["--param", "springs.stiffness=[1]", "--engine", "ray", "--address", "ray://127.0.0.1:1"],
     "needs pip install 'ray[client]'" if importlib.util.find_spec("grpc") is None else "nothing answers at"),
    (["--param", "springs.stiffness=[1]", "--engine", "ray", "--address", "[::1]:1"], "nothing answers at ::1:1"),
    (["--param", "springs.stiffness=[1]", "--engine", "ray", "--address", "nohost"], "expected auto, ray://"),
    # a user audit of the wedge: tracebacks, keys that did nothing, messages that named the wrong thing
    (["--param", "springs.stiffness=[1, 2]", "--set", "springs.stiffness=5"],
     "--param springs.stiffness=[1, 2]: --set springs.stiffness fixes that key for every variant"),
    (["--param", "render.frames=[2, 3]", "--frames", "2"], "--frames 2 sets every variant's frame count"),
    (["--param", "springs.stiffness=[1, 2]", "--mode", "random", "--samples", "1", "--seed", "-1"],
     "--seed: must be >= 0, got -1"),
    (["--param", "solver.substeps=1.2:1.8", "--mode", "random", "--samples", "2"],
     "solver.substeps takes integers, and none lies from 1.2 to 1.8"),
    (["--param", "solver.substeps=1:1e30", "--mode", "random", "--samples", "2"], "within +-1e+12"),
    (["--param", "gravity.3=[1, 2]"], "--param gravity.3=[1, 2]: gravity has no item 3"),
])
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, capsys, extra, words):
    out = tmp_path / "w"
    assert main([str(CAN), "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: ") and words in err
    assert not out.exists()


def test_an_out_that_cannot_be_a_folder_is_exit_2(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    assert main([str(CAN), "--param", "springs.stiffness=[1]", "--out", str(tmp_path / "file" / "w")]) == 2
    assert "--out" in capsys.readouterr().err and sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_ctrl_c_is_exit_130(tmp_path, capsys, monkeypatch):
    """Ctrl-C and SIGTERM share the stop (tests/test_wedge_run.py sends SIGTERM, 143); Ctrl-C exits 130."""
    from crushfx.wedge import __main__ as wedge_main

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(wedge_main, "run_variants", interrupted)
    assert main([str(CAN), "--param", "springs.stiffness=[1]", "--out", str(tmp_path / "w"), "--frames", "1"]) == 130
    assert "interrupted: 0 of 1 variants complete" in capsys.readouterr().err
    assert [r["status"] for r in csv.DictReader(open(tmp_path / "w" / "wedge.csv"))] == ["not run"]


def test_a_second_interrupt_while_the_workers_stop_still_removes_the_unfinished_folders(tmp_path):
    """Ctrl-C stops the engine, then removes every unfinished .tmp-<id>; a second Ctrl-C during the stop (the
    workers finish their frame first) skipped the removal."""
    from crushfx.wedge.__main__ import run_variants

    class Engine:
        capacity = 2

        def submit(self, job):
            (tmp_path / f".tmp-{job['id']}").mkdir()
            return job["id"]

        def wait(self, handles):
            raise KeyboardInterrupt  # the first Ctrl-C

        def stop(self, handles):
            raise KeyboardInterrupt  # the second, while the workers stop

    with pytest.raises(KeyboardInterrupt):
        run_variants(Engine(), [{"id": "a"}, {"id": "b"}], tmp_path, progress=False)
    assert not list(tmp_path.iterdir())


def test_sigterm_before_the_variants_run_is_exit_143_and_the_handler_is_restored(tmp_path, capsys, monkeypatch):
    """SIGTERM while the variants are planned (a mesh being read) or the engine starts: exit 143, one line, no
    traceback; the process's own SIGTERM handler is back afterwards."""
    import signal

    from crushfx.wedge import __main__ as wedge_main

    def terminated(args):
        wedge_main._on_sigterm(signal.SIGTERM, None)

    monkeypatch.setattr(wedge_main, "plan", terminated)
    before = signal.getsignal(signal.SIGTERM)
    assert main([str(CAN), "--param", "springs.stiffness=[1]", "--out", str(tmp_path / "w")]) == 143
    assert capsys.readouterr().err.strip() == "interrupted" and signal.getsignal(signal.SIGTERM) is before
    assert not (tmp_path / "w").exists()


def test_an_empty_out_is_exit_2_and_writes_nothing_here(tmp_path, capsys, monkeypatch):
    """``--out ""`` is the current folder to pathlib: the whole wedge was written where it was started."""
    monkeypatch.chdir(tmp_path)
    assert main([str(CAN), "--param", "springs.stiffness=[1]", "--out", ""]) == 2
    assert capsys.readouterr().err.strip() == "error: --out: an empty path"
    assert list(tmp_path.iterdir()) == []


def test_a_folder_for_a_scene_and_a_scene_without_its_mesh_name_the_scene(tmp_path, capsys):
    assert main([str(ROOT / "configs"), "--param", "springs.stiffness=[1]", "--out", str(tmp_path / "w")]) == 2
    assert capsys.readouterr().err.strip().endswith("configs: a folder, not a scene file")
    scene = tmp_path / "nomesh.toml"
    scene.write_text('[body]\nmesh = "nosuch.obj"\n')
    assert main([str(scene), "--param", "springs.stiffness=[1]", "--out", str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err.strip()  # the scene's own mesh: not "--param: the variant springs.stiffness=1"
    assert err.startswith(f"error: {scene}: body.mesh nosuch.obj: mesh file not found") and "--param" not in err
    assert not (tmp_path / "w").exists()


def test_missing_scene_is_exit_2(tmp_path, capsys):
    assert main([str(tmp_path / "none.toml"), "--param", "springs.stiffness=[1]", "--out", str(tmp_path / "w")]) == 2
    assert "none.toml: no such scene file" in capsys.readouterr().err


def test_csv_and_contact_sheet(tmp_path):
    rng = np.random.default_rng(0)
    tiles = []
    for i in range(5):
        png = tmp_path / f"{i}.png"
        Image.fromarray(rng.integers(0, 255, (60, 96, 3), dtype=np.uint8)).save(png)
        tiles.append((png if i != 4 else None, [f"k={i}", f"id{i}"], i == 4))
    layout = report.contact_sheet(tmp_path / "sheet.png", tiles)
    sheet = np.asarray(Image.open(tmp_path / "sheet.png").convert("RGB")).astype(int)
    assert (layout.cols, layout.rows) == (3, 2) and sheet.shape == (layout.size[1], layout.size[0], 3)
    assert layout.tile_h == round(192 * 60 / 96)
    for i in range(5):
        left, top, right, bottom = layout.tile_box(i)
        tile = sheet[top:bottom, left:right]
        band = sheet[bottom:bottom + layout.label_h, left:right]
        assert tile.std() > 20 if i < 4 else np.all(tile == report.FAILED_TILE)  # the picture / a failed tile
        assert (np.abs(band - report.BACKGROUND).max(axis=2) > 60).sum() > 30  # text drawn under it
    empty = layout.tile_box(5)  # the sixth cell has no variant: background only
    assert np.all(sheet[empty[1]:empty[3], empty[0]:empty[2]] == report.BACKGROUND)
    rows = [{"id": "a", "status": "ok", "k": 1, "crushed_height": 0.5, "axis": [0, 1, 0]},
            {"id": "b", "status": "failed", "k": 2, "exit_code": 3, "message": "unstable: x"}]
    report.write_csv(tmp_path / "w.csv", rows, ["k"])
    got = list(csv.DictReader(open(tmp_path / "w.csv")))
    assert [r["id"] for r in got] == ["a", "b"] and got[0]["crushed_height"] == "0.5" and got[1]["exit_code"] == "3"
    assert got[1]["message"] == "unstable: x" and got[1]["crushed_height"] == ""


def test_plots_of_an_earlier_wedge_into_the_folder_go(tmp_path):
    """A rerun with other --param keys left the old *_vs_<key>.png beside the new ones; other files stay."""
    (tmp_path / "plots").mkdir()
    (tmp_path / "plots" / "crushed_height_vs_springs.stiffness.png").write_bytes(b"old")
    (tmp_path / "plots" / "notes.txt").write_text("mine")
    rows = [{"id": i, "status": "ok", "k": k, "crushed_height": 0.1 * k} for i, k in (("a", 1), ("b", 2))]
    written = report.plots(tmp_path / "plots", rows, ["k"])
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == sorted([*(p.name for p in written), "notes.txt"])
    assert (tmp_path / "plots" / "crushed_height_vs_k.png") in written


class _ScriptedEngine:
    """run_variants' engine with scripted exit codes per job id (each attempt takes the next), writing the
    temporary folder a worker would."""

    capacity = 1

    def __init__(self, out, codes):
        self.out, self.codes, self.runs = out, {k: list(v) for k, v in codes.items()}, []

    def submit(self, job):
        self.runs.append(job["id"])
        return job["id"]

    def wait(self, handles):
        return handles[:1]

    def result(self, handle, job):
        tmp = self.out / f".tmp-{job['id']}"
        tmp.mkdir()
        rc = self.codes[job["id"]].pop(0)
        (tmp / "metrics.json").write_text(json.dumps({"exit_code": rc, "message": f"rc {rc}"}))
        return rc, tmp


def test_a_crash_is_retried_once_and_a_refusal_or_blow_up_is_not(tmp_path):
    """A killed worker (-9) may not fail again: one retry; the worker's exit 2 (the scene refused) and 3 (unstable)
    would: they cost a whole second run each before."""
    from crushfx.wedge.__main__ import run_variants

    codes = {"aaaaaaaaaaaa": [-9, 0], "bbbbbbbbbbbb": [-9, -9], "cccccccccccc": [3], "dddddddddddd": [2]}
    engine = _ScriptedEngine(tmp_path, codes)
    failed = run_variants(engine, [{"id": k} for k in codes], tmp_path, progress=False)
    assert sorted(engine.runs) == sorted(["aaaaaaaaaaaa"] * 2 + ["bbbbbbbbbbbb"] * 2 + ["cccccccccccc", "dddddddddddd"])
    assert is_complete(tmp_path, "aaaaaaaaaaaa") and set(failed) == {"bbbbbbbbbbbb", "cccccccccccc", "dddddddddddd"}
    assert failed["cccccccccccc"] == "exit 3: rc 3"


def test_a_variant_not_run_is_a_grey_tile_not_a_failed_one(tmp_path):
    layout = report.contact_sheet(tmp_path / "s.png", [(None, ["k=1", "abc not run"], False),
                                                        (None, ["k=2", "abd FAILED exit 3"], True)])
    sheet = np.asarray(Image.open(tmp_path / "s.png").convert("RGB")).astype(int)
    for i, colour in ((0, report.NOT_RUN_TILE), (1, report.FAILED_TILE)):
        left, top, right, bottom = layout.tile_box(i)
        assert np.all(sheet[top:bottom, left:right] == colour)
