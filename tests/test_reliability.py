"""Issue 7: nothing lost on interruption, resumed runs bit-identical, determinism across thread counts, and a
non-finite state caught within a frame with the step, the worst spring / vertex and a stable dt in the message."""

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
import types
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

import crushfx
from crushfx import checkpoint
from crushfx.cli import main
from crushfx.render import window

# one worker runs this module under pytest-xdist (make test): its module-scoped fixture is made once
pytestmark = pytest.mark.xdist_group("reliability")

ROOT = Path(__file__).resolve().parent.parent
SMALL = ["--no-progress", "--set", "render.width=160", "--set", "render.height=120"]


def state_arrays(path) -> dict:
    with np.load(path) as data:
        return {k: data[k] for k in data.files if k != "meta"}


def test_resume_is_bit_identical_to_the_uninterrupted_run(tmp_path, capsys):
    """8 frames in one go == 4 frames, checkpoint, resume to 8: every saved array equal bit for bit, same time."""
    a, b, c = (tmp_path / f"{n}.npz" for n in "abc")
    assert main(["configs/can_crush.toml", "--headless", "--frames", "8", "--out", str(tmp_path / "a.mp4"),
                 "--save-state", str(a), *SMALL]) == 0
    assert main(["configs/can_crush.toml", "--headless", "--frames", "4", "--out", str(tmp_path / "b.mp4"),
                 "--save-state", str(b), "--checkpoint-every", "2", *SMALL]) == 0
    assert checkpoint.read_meta(b)["frame"] == 4  # the state of the frame after the last one rendered
    assert main(["configs/can_crush.toml", "--headless", "--frames", "8", "--resume", str(b), "--out",
                 str(tmp_path / "c.mp4"), "--save-state", str(c), *SMALL]) == 0
    assert len(list(iio.imiter(tmp_path / "c.mp4"))) == 4  # frames 4..7: b.mp4's 0..3 continued, none twice
    ra, rc = state_arrays(a), state_arrays(c)
    assert ra.keys() == rc.keys() and "state/particle_x" in ra
    for k in ra:
        assert ra[k].dtype == rc[k].dtype and np.array_equal(ra[k], rc[k]), k
    ma, mc = checkpoint.read_meta(a), checkpoint.read_meta(c)
    sim = crushfx.Simulation(crushfx.load_config("configs/can_crush.toml"))
    substeps = sim.cfg.solver.substeps  # xpbd's "auto" chooses them (with contact: a press under 0.4 thicknesses)
    sim.close()
    assert (ma["time"], ma["steps"], ma["frame"]) == (mc["time"], mc["steps"], mc["frame"]) == (ma["time"],
                                                                                               8 * substeps, 8)
    assert not list(tmp_path.glob(".*partial*"))


def test_direct_model_resume_is_bit_identical(tmp_path, capsys):
    a, b, c = (tmp_path / f"{n}.npz" for n in "abc")
    base = ["configs/direct_bobbing.toml", "--headless", *SMALL]
    assert main([*base, "--frames", "6", "--out", str(tmp_path / "a.gif"), "--save-state", str(a)]) == 0
    assert main([*base, "--frames", "3", "--out", str(tmp_path / "b.gif"), "--save-state", str(b)]) == 0
    assert main([*base, "--frames", "6", "--resume", str(b), "--out", str(tmp_path / "c.gif"),
                 "--save-state", str(c)]) == 0
    ra, rc = state_arrays(a), state_arrays(c)
    assert all(np.array_equal(ra[k], rc[k]) for k in ra) and "state/particle_deformed" in ra
    assert checkpoint.read_meta(a)["time"] == checkpoint.read_meta(c)["time"]


def test_sigterm_finishes_video_trace_and_checkpoint_then_resume_matches(tmp_path):
    """SIGTERM mid-run: exit 143, a playable video and a trace with the frames so far, a checkpoint of the next
    frame; resuming it two frames further equals an uninterrupted run to that frame."""
    out, trace = tmp_path / "i.mp4", tmp_path / "i.jsonl"
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    proc = subprocess.Popen([sys.executable, str(ROOT / "main.py"), "configs/can_crush.toml", "--headless",
                             "--frames", "100000", "--out", str(out), "--trace", str(trace), *SMALL],
                            cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
    partial = tmp_path / ".i.jsonl.partial"
    deadline = time.time() + 120
    while time.time() < deadline and (not partial.exists() or len(partial.read_text().splitlines()) < 5):
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("[Taichi]")]
    assert len(lines) == 1 and lines[0].startswith("interrupted by SIGTERM"), err
    shown = len(list(iio.imiter(out)))
    rows = [json.loads(r) for r in trace.read_text().splitlines()]
    ck = out.with_suffix(".interrupted.npz")
    assert shown >= 5 and [r["frame"] for r in rows] == list(range(shown))
    # the state of the next frame, whenever the signal came: a resumed run renders it first, none twice
    assert checkpoint.read_meta(ck)["frame"] == shown
    assert f"before frame {shown};" in lines[0]
    assert not list(tmp_path.glob(".*partial*"))
    r, u = tmp_path / "r.npz", tmp_path / "u.npz"
    assert main(["configs/can_crush.toml", "--headless", "--frames", str(shown + 2), "--resume", str(ck), "--out",
                 str(tmp_path / "r.mp4"), "--save-state", str(r), *SMALL]) == 0
    assert main(["configs/can_crush.toml", "--headless", "--frames", str(shown + 2), "--out", str(tmp_path / "u.mp4"),
                 "--save-state", str(u), *SMALL]) == 0
    ru, rr = state_arrays(u), state_arrays(r)
    assert all(np.array_equal(ru[k], rr[k]) for k in ru)


def _signal_during(monkeypatch, owner, name, *signums, when=lambda *a: True):
    """Make ``owner.name`` send ``signums`` to this process (once, the first time ``when(args)`` holds) before it
    runs: a signal at that moment of a headless run."""
    original, sent = getattr(owner, name), []

    def wrapped(*args, **kwargs):
        if not sent and when(*args):
            sent.append(True)
            for signum in signums:
                os.kill(os.getpid(), signum)
        return original(*args, **kwargs)

    monkeypatch.setattr(owner, name, wrapped)


def _small_cfg(scene):
    return crushfx.load_config(ROOT / "configs" / scene, ["render.width=96", "render.height=64"])


def test_a_signal_while_the_outputs_are_put_in_place_waits_for_them(tmp_path, monkeypatch):
    """A user audit: a Ctrl-C as the last frame's outputs were finished removed the USD, the trace and the
    checkpoint (SIGTERM left partial files). The signal now waits: every output whole, then 143 saying so."""
    from crushfx import headless

    _signal_during(monkeypatch, headless.TraceWriter, "finish", signal.SIGTERM, signal.SIGTERM)  # twice: held
    out, trace, ck = tmp_path / "v.gif", tmp_path / "t.jsonl", tmp_path / "ck.npz"
    with crushfx.Simulation(_small_cfg("bouncy.toml")) as sim, pytest.raises(checkpoint.Interrupted) as exc:
        headless.render_headless(sim, out, frames=3, trace=trace, save_state=ck, progress=False)
    assert exc.value.exit_code == 143 and "after the last frame: every frame rendered and every output complete" \
        in exc.value.message and str(ck) in exc.value.message
    assert len(list(iio.imiter(out))) == 3 and len(trace.read_text().splitlines()) == 3
    assert checkpoint.read_meta(ck)["frame"] == 3 and not list(tmp_path.glob(".*"))


def test_a_second_sigterm_stops_at_once_with_143_and_the_frames_so_far(tmp_path, monkeypatch):
    """The second signal ended the run with 130 whatever it was, and said only "interrupted"."""
    from crushfx import headless

    out, trace = tmp_path / "v.gif", tmp_path / "t.jsonl"
    with crushfx.Simulation(_small_cfg("bouncy.toml")) as sim:
        _signal_during(monkeypatch, type(sim), "step_frame", signal.SIGTERM, signal.SIGTERM,
                       when=lambda s: s.solver.n_steps >= 2 * s.cfg.solver.substeps)  # in the third frame's step
        with pytest.raises(checkpoint.Interrupted) as exc:
            headless.render_headless(sim, out, frames=10, trace=trace, progress=False)
    assert exc.value.exit_code == 143 and exc.value.message.startswith("interrupted again by SIGTERM: stopped at once")
    rows = [json.loads(r)["frame"] for r in trace.read_text().splitlines()]
    assert rows == [0, 1, 2] and len(list(iio.imiter(out))) == 3 and not list(tmp_path.glob(".*"))


def test_an_interrupted_fracture_scene_names_the_first_frame_it_did_not_render(tmp_path, monkeypatch):
    """Without a checkpoint (fracture), a signal before a frame's step said "before frame 2" of a run whose video and
    trace held frames 0-2."""
    from crushfx import headless

    _signal_during(monkeypatch, headless.TraceWriter, "write", signal.SIGINT, when=lambda _self, frame, *_: frame == 2)
    out, trace = tmp_path / "v.mp4", tmp_path / "t.jsonl"  # a gif merges the tear's first, alike frames
    with crushfx.Simulation(_small_cfg("sheet_tear.toml")) as sim, pytest.raises(checkpoint.Interrupted) as exc:
        headless.render_headless(sim, out, frames=10, trace=trace, progress=False)
    assert exc.value.exit_code == 130 and "before frame 3; no checkpoint" in exc.value.message
    assert len(trace.read_text().splitlines()) == 3 and len(list(iio.imiter(out))) == 3


@pytest.fixture(scope="module")
def checkpoint_dir(tmp_path_factory):
    """A folder with b.npz (the can after 3 frames) and junk.npz (random bytes), made once for the cases below."""
    d = tmp_path_factory.mktemp("checkpoints")
    (d / "junk.npz").write_bytes(os.urandom(300))
    assert main(["configs/can_crush.toml", "--headless", "--frames", "3", "--out", str(d / "b.mp4"),
                 "--save-state", str(d / "b.npz"), *SMALL]) == 0
    return d


def edited(src: Path, dst: Path, meta=None, arrays=None) -> Path:
    """A copy of checkpoint ``src`` at ``dst`` as a hand edit would leave it: ``meta(record)`` and ``arrays(dict)``
    change it in place (or return a replacement meta record)."""
    with np.load(src) as data:
        out = {k: data[k] for k in data.files}
    record = json.loads(bytes(out["meta"]).decode())
    if meta is not None:
        record = meta(record) or record
    if arrays is not None:
        arrays(out)
    out["meta"] = np.frombuffer(json.dumps(record).encode(), np.uint8)
    np.savez(dst, **out)
    return dst


def _drop(key):
    def drop(r):
        del r[key]
    return drop


def _put(key, value):
    def put(r):
        *path, last = key.split(".")
        for p in path:
            r = r[p]
        r[last] = value
    return put


@pytest.mark.parametrize("meta,arrays,needle", [
    (_drop("dt"), None, "meta record: dt is missing"),
    (_put("dt", "fast"), None, 'meta record: dt has a bad value "fast"'),
    (_put("dt", -1e-4), None, "dt must be > 0"),
    (_put("push", [0, 0]), None, "meta record: push has a bad value"),
    (_put("gravity", [0, float("nan"), 0]), None, "meta record: gravity has a bad value"),
    (_put("frame", 2.5), None, "meta record: frame has a bad value"),
    (_put("steps", True), None, "meta record: steps has a bad value"),
    (_put("model", "rigid"), None, "meta record: model must be one of"),
    (_put("contact.cell", 0), None, "contact.cell must be > 0"),
    (_put("contact", [1]), None, "contact must be a table"),
    (lambda r: [r], None, "not a CrushFX checkpoint"),
    (_put("format", 1), None, "written by another CrushFX version (checkpoint format 1; this one reads 2)"),
    (_drop("format"), None, "not a CrushFX checkpoint"),
    (None, lambda a: a.update({"host/masses": -a["host/masses"]}), "host/masses must be finite and > 0"),
    (None, lambda a: a.pop("host/stiffness"), "host/stiffness is missing"),
    (None, lambda a: a.update({"host/stiffness": a["host/stiffness"][:5]}), "host/stiffness is missing or is not"),
])
def test_hand_edited_spring_checkpoint_is_one_line_and_exit_2(checkpoint_dir, tmp_path, capsys, monkeypatch, meta,
                                                            arrays, needle):
    """A checkpoint whose meta record or host arrays were edited by hand is refused, naming the key, before the
    scene is built (it was refused after its kernels compiled, seconds later): never a traceback."""
    bad = edited(checkpoint_dir / "b.npz", tmp_path / "bad.npz", meta, arrays)
    monkeypatch.setattr(crushfx.simulation, "Simulation", _not_built)
    capsys.readouterr()
    code = main(["configs/can_crush.toml", "--resume", str(bad), "--headless", "--frames", "4", "--out",
                 str(tmp_path / "o.mp4"), *SMALL])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code == 2 and len(err) == 1 and needle in err[0] and str(bad) in err[0], err


def _not_built(*_args, **_kwargs):
    raise AssertionError("the scene was built before the checkpoint was refused")


def _set_row(key, row, value):
    def edit(a):
        a[key] = a[key].copy()
        a[key][row] = value
    return edit


def test_hand_edited_state_is_refused_before_anything_is_written(checkpoint_dir, tmp_path, capsys):
    """Values of the saved state a step relies on are checked before any field is written: NaN positions (they were
    reported as the scene going unstable, with a smaller dt to try), pin flags, negative rest lengths, and
    self-contact's counts and indices (an index out of range reads past a field). The scene, refused each time,
    still holds its own state."""
    edits = [(_set_row("state/particle_x", (5, 0), np.nan), "field particle_x holds NaN or Inf"),
             (_set_row("state/particle_pinned", 3, 7), "field particle_pinned must be from 0 to 1"),
             (_set_row("state/spring_rest_length", 2, -1.0), "field spring_rest_length must be >= 0.0"),
             (_set_row("contact/vt_pairs", (0, 1), 10 ** 6), "contact field vt_pairs holds an index out of range"),
             (_set_row("contact/ee_active", (0, 3), -1), "contact field ee_active holds an index out of range"),
             (_set_row("contact/n_ee", (), 10 ** 9), "contact field n_ee must be from 0 to"),
             (_set_row("contact/near_start", 1, -5), "contact field near_start is not a list of offsets")]
    with crushfx.Simulation(crushfx.load_config("configs/can_crush.toml")) as sim:
        x = sim.positions()
        for k, (edit, needle) in enumerate(edits):
            bad = edited(checkpoint_dir / "b.npz", tmp_path / f"bad{k}.npz", arrays=edit)
            with pytest.raises(crushfx.ConfigError, match=re.escape(needle)):
                checkpoint.load_state(sim, bad)
        assert np.array_equal(sim.positions(), x) and sim.time == 0.0
    capsys.readouterr()
    bad = tmp_path / "bad0.npz"
    assert main(["configs/can_crush.toml", "--resume", str(bad), "--headless", "--frames", "4", "--out",
                 str(tmp_path / "o.mp4"), *SMALL]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "particle_x holds NaN or Inf" in err[0], err


def test_hand_edited_direct_checkpoint_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    """The direct model's saved panel values and direction are checked as the panel's setters check them, before
    the scene is built."""
    base = ["configs/direct_bobbing.toml", "--headless", *SMALL]
    good = tmp_path / "d.npz"
    assert main([*base, "--frames", "1", "--out", str(tmp_path / "d.gif"), "--save-state", str(good)]) == 0
    for meta, needle in [(_put("params.radius", -1), "direct.radius: must be a finite number > 0"),
                         (_put("params.noise", "x"), 'meta record: params.noise has a bad value "x"'),
                         (_put("params.c", True), "meta record: params.c has a bad value true"),
                         (lambda r: r["params"].clear(), "meta record: params.strength is missing"),
                         (_put("next_key", -1), "next_key must be from 0 to 0 (the scene's timeline keys), got -1"),
                         (_put("next_key", 5), "next_key must be from 0 to 0"),
                         (_put("direction", [0, 0, 0]), "direction: must be a finite non-zero vector"),
                         (_put("running", 1), "meta record: running has a bad value"),
                         (_drop("next_key"), "meta record: next_key is missing")]:
        bad = edited(good, tmp_path / "bad.npz", meta)
        capsys.readouterr()
        with monkeypatch.context() as mp:
            mp.setattr(crushfx.simulation, "Simulation", _not_built)
            code = main([*base, "--frames", "3", "--resume", str(bad), "--out", str(tmp_path / "o.gif")])
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert code == 2 and len(err) == 1 and needle in err[0], (needle, err)
    assert main([*base, "--frames", "3", "--resume", str(edited(good, tmp_path / "same.npz")), "--out",
                 str(tmp_path / "o.gif")]) == 0  # the copy itself, unedited, resumes


@pytest.mark.parametrize("args,needle", [
    (["configs/glass_pane.toml", "--save-state", "{d}/x.npz"], "fracture scenes cannot be checkpointed"),
    # before the build too (it was "saved from another scene or config", which no checkpoint could mend)
    (["configs/glass_pane.toml", "--resume", "{d}/b.npz"], "fracture scenes cannot be checkpointed"),
    (["configs/can_crush.toml", "--resume", "{d}/b.npz", "--set", "springs.dihedral_stiffness=0.01"],
     "dihedral_stiffness > 0 cannot be checkpointed"),
    (["configs/can_crush.toml", "--resume", "{d}/missing.npz"], "no such checkpoint"),
    (["configs/can_crush.toml", "--resume", "{d}/junk.npz"], "not a CrushFX checkpoint"),
    (["configs/can_crush.toml", "--resume", "{d}/b.npz", "--set", "springs.stiffness=61"],
     "another scene or config (springs.stiffness differ"),
    # a frame's simulated time: resumed at 60 fps, the exports' frame times were the new fps's, the physics the old's
    (["configs/can_crush.toml", "--resume", "{d}/b.npz", "--set", "render.fps=60"], "render.fps"),
    (["configs/bouncy.toml", "--resume", "{d}/b.npz"], "another scene or config"),
    (["configs/can_crush.toml", "--resume", "{d}/b.npz", "--frames", "3"], "at frame 3, nothing to render before "
                                                                             "--frames 3"),
    (["configs/can_crush.toml", "--resume", "{d}/b.npz", "--set", "render.frames=2"], "render.frames 2 (give "
                                                                                        "--frames)"),
    (["configs/can_crush.toml", "--checkpoint-every", "2"], "needs --save-state"),
    (["configs/can_crush.toml", "--save-state", "{d}/x.txt"], "must end in .npz"),
    # a user audit: messages that named the wrong thing
    (["configs/can_crush.toml", "--resume", "{d}"], "a folder, not a checkpoint"),
    (["configs/can_crush.toml", "--checkpoint-every", "0", "--save-state", "{d}/x.npz"], "K must be >= 1, got 0"),
])
def test_bad_checkpoint_use_is_one_line_and_exit_2(checkpoint_dir, tmp_path, capsys, args, needle):
    capsys.readouterr()
    code = main([a.format(d=checkpoint_dir) for a in args] + ["--headless", "--out", str(tmp_path / "o.mp4"), *SMALL])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code == 2 and len(err) == 1 and needle in err[0], err


def test_a_resumed_run_does_not_write_over_the_first_parts_outputs(checkpoint_dir, tmp_path, capsys):
    """A user audit: a resume with the first run's --out (or trace, or export) replaced its frames, silently; a
    trace written on the checkpoint being read destroyed it. Each is one line, exit 2, nothing written; a resume
    without --out goes to <scene>_from_<frame>.mp4, beside the first part's <scene>.mp4."""
    from crushfx import cli

    d, base = checkpoint_dir, ["configs/can_crush.toml", "--headless", "--frames", "5", *SMALL]
    ck, before = d / "b.npz", (d / "b.npz").read_bytes()
    for extra, needle in (
            (["--out", str(d / "b.mp4")], f"--out {d / 'b.mp4'}: the run that saved {ck} wrote its frames before 3 "
                                          "there; this one renders from frame 3"),
            (["--out", str(tmp_path / "c.mp4"), "--trace", str(ck)], f"--trace {ck}: the checkpoint that --resume "
                                                                     "reads"),
            (["--out", str(tmp_path / "c.mp4"), "--trace", str(tmp_path / "c.interrupted.npz")],
             "where an interrupted run saves its checkpoint")):
        capsys.readouterr()
        code = main([*base, "--resume", str(ck), *extra])
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert code == 2 and len(err) == 1 and needle in err[0], err
    assert ck.read_bytes() == before and not (tmp_path / "c.mp4").exists()
    assert cli._default_out(Path("configs/can_crush.toml"), ck).name == "can_crush_from_00003.mp4"
    assert cli._default_out(Path("configs/can_crush.toml")).name == "can_crush.mp4"


def test_a_resumed_run_continues_a_per_frame_export_and_keeps_a_single_file_ones(tmp_path, capsys):
    """Files per frame (ply) continue in the first run's folder (frame_00002.ply after frame_00001.ply); a USD file
    or point cache of the first part, and its trace, would be replaced: refused."""
    base = ["configs/bouncy.toml", "--headless", *SMALL]
    first = ["--out", str(tmp_path / "a.mp4"), "--trace", str(tmp_path / "a.jsonl"), "--save-state"]
    assert main([*base, "--frames", "2", *first, str(tmp_path / "s.npz"), "--export", str(tmp_path / "seq")]) == 0
    assert main([*base, "--frames", "4", "--resume", str(tmp_path / "s.npz"), "--out", str(tmp_path / "b.mp4"),
                 "--export", str(tmp_path / "seq")]) == 0
    assert sorted(p.name for p in (tmp_path / "seq").iterdir()) == [f"frame_{k:05d}.ply" for k in range(4)]
    assert main([*base, "--frames", "2", *first, str(tmp_path / "u.npz"), "--export", str(tmp_path / "usd"),
                 "--export-format", "usda"]) == 0
    for extra, needle in ((["--export", str(tmp_path / "usd"), "--export-format", "usda"], "--export"),
                          (["--trace", str(tmp_path / "a.jsonl")], "--trace")):
        capsys.readouterr()
        code = main([*base, "--frames", "4", "--resume", str(tmp_path / "u.npz"), "--out", str(tmp_path / "c.mp4"),
                     *extra])
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert code == 2 and len(err) == 1 and err[0].startswith(f"error: {needle} ") and "wrote its frames" in err[0]
    assert not (tmp_path / "c.mp4").exists()


def test_a_damaged_member_of_a_checkpoint_is_one_line(checkpoint_dir, tmp_path, capsys):
    """A bad CRC inside a readable archive raised zipfile's traceback (exit 1) from the checks."""
    import zipfile

    bad = tmp_path / "bad.npz"
    data = bytearray((checkpoint_dir / "b.npz").read_bytes())
    with zipfile.ZipFile(checkpoint_dir / "b.npz") as z:
        info = next(i for i in z.infolist() if i.filename == "state/particle_x.npy")
    data[info.header_offset + 30 + len(info.filename) + len(info.extra) + 200] ^= 0xFF
    bad.write_bytes(bytes(data))
    capsys.readouterr()
    code = main(["configs/can_crush.toml", "--headless", "--frames", "5", "--resume", str(bad), "--out",
                 str(tmp_path / "o.mp4"), *SMALL])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code == 2 and len(err) == 1 and "state/particle_x is damaged (BadZipFile" in err[0], err
    assert not (tmp_path / "o.mp4").exists()


def probes(thread_counts, *names: str) -> list[dict]:
    """The determinism probe with each thread count, the processes side by side (a thread count is fixed at
    ti.init): per count, {case: row}."""
    procs = [subprocess.Popen([sys.executable, str(ROOT / "tests" / "_determinism_probe.py"), *names], cwd=ROOT,
                              env={**os.environ, "CRUSHFX_THREADS": str(n)}, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for n in thread_counts]
    outs = [p.communicate(timeout=400) for p in procs]  # each reads its own pipes: neither can block the other
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
    return [{row["case"]: row for row in map(json.loads, (ln for ln in out.splitlines() if ln.startswith("{")))}
            for out, _ in outs]


def test_positions_bit_identical_across_thread_counts():
    """solver.deterministic (default): the same scene gives the same position bytes with 1 and 2 threads, for every
    kernel form (serialized frame, parallel springs, xpbd serial and coloured, implicit CG reductions in f64,
    parallel fracture with remeshing, direct model). (With solver.deterministic = false the f64 implicit case
    differs between 1 and 2 threads.)"""
    one, two = probes((1, 2))
    assert one.keys() == two.keys() and len(one) == 7
    assert one["fracture_parallel"]["fractures"] > 0  # the remesher ran
    for case in one:
        assert one[case]["sha"] == two[case]["sha"], case


# -- non-finite state: caught within the frame, the message names step, worst spring and a stable dt ----------
def test_spring_model_blow_up_names_step_spring_and_stable_dt(make_sim):
    # the explicit step (the scene's xpbd is stable at any dt)
    sim = make_sim(crushfx.load_config("configs/can_crush.toml", ['solver.integrator="symplectic_euler"']))
    sim.solver.dt = 20 * sim.solver.dt_stable  # far past the explicit limit
    with pytest.raises(crushfx.UnstableError) as err:
        for _ in range(50):
            sim.step_frame()
    msg = str(err.value)
    assert "step " in msg and "most strained spring" in msg and "stable dt" in msg
    stable = float(msg.split("stable dt for this scene is about ")[1].split(" s")[0])
    assert math.isclose(stable, sim.solver.dt_stable, rel_tol=1e-2)
    assert sim.solver.n_steps % sim.cfg.solver.substeps == 0  # caught at the end of the frame it happened in


def test_serial_frame_checks_the_state_it_leaves_like_the_separate_kernels(make_sim):
    """The serialized frame returns the finiteness test with its step (no extra launch): the lowest non-finite
    particle and the top speed equal diagnostics.first_nonfinite / max_speed on the same state, bit for bit, and the
    error names that particle; a finite but runaway particle is caught as divergent and named the same way."""
    from crushfx.physics import diagnostics

    x = np.random.default_rng(3).uniform(-0.1, 0.1, (16, 3))
    edges = np.stack([np.arange(0, 16, 2), np.arange(1, 16, 2)], axis=1)
    cfg = {"gravity": [0, 0, 0], "solver": {"dt": 1e-3}, "springs": {"stiffness": 0.0, "damping": 0.0}}
    for bad, value, needle in ((11, np.nan, "non-finite (particle 6)"), (11, 1e7, "divergent (particle {} moves")):
        sim = make_sim(cfg, vertices=x, edges=edges)
        assert sim.solver.frame is not None
        v = np.random.default_rng(4).normal(size=(16, 3))
        v[bad, 1] = value
        v[6, 0] = np.inf if np.isnan(value) else v[6, 0]  # the lower of two non-finite pairs is named
        sim.solver.state.particle_v.from_numpy(v.astype(np.float32))
        launches = sim.solver.launches
        sim.solver.step(3)
        worst, top = sim.solver.frame.health
        model, state = sim.solver.model, sim.solver.state
        first = diagnostics.first_nonfinite(model, state)
        assert worst == (first if first >= 0 else model.n_particles) and top == diagnostics.max_speed(model, state)
        assert sim.solver.launches == launches + 1
        if np.isfinite(value):  # named: the fastest, 11 or the other end of its spring (the strain limit shares it)
            fastest = int(np.argmax(np.linalg.norm(state.particle_v.to_numpy(), axis=1)))
            assert fastest in (10, 11)
            needle = needle.format(fastest)
        with pytest.raises(crushfx.UnstableError, match=re.escape(needle)):
            sim.solver.check_finite()


def test_fracture_blow_up_is_caught(make_sim):
    # without self-contact: its displacement bounds would keep the unstable state finite (and wrong) for longer
    sim = make_sim(crushfx.load_config("configs/glass_pane.toml", overrides=["contact.self=false"]))
    sim.solver.dt = 50 * sim.solver.dt_stable
    with pytest.raises(crushfx.UnstableError) as err:
        for _ in range(50):
            sim.step_frame()
    assert "step " in str(err.value) and "stable dt" in str(err.value)


def test_direct_model_non_finite_names_step_and_vertex(make_sim):
    sim = make_sim("configs/direct_barrel.toml")
    sim.step_frame()
    d = sim.deformed()
    d[17] = np.nan
    sim.solver.state.particle_deformed.from_numpy(d.astype(sim.solver.model.np_real))
    with pytest.raises(crushfx.UnstableError) as err:
        sim.step_frame()
    msg = str(err.value)
    # caught at the end of the very frame; the NaN has spread through the centroid to every vertex by then
    assert f"step {2 * sim.cfg.solver.substeps}," in msg and "vertex 0 " in msg and "dt = " in msg


def test_window_pauses_and_shows_the_message_on_unstable(capsys):
    """The window's frame step: an UnstableError pauses the session and sets the on-screen message; the message
    goes to stderr once (a window audit: the frame in flight behind it failed too and said it again)."""

    def boom(_n):
        raise crushfx.UnstableError("simulation became non-finite at t = 1 s (step 3)")

    w = types.SimpleNamespace(paused=False, step_once=False, message="", sim=types.SimpleNamespace(step=boom),
                              tuning=types.SimpleNamespace(substeps=4), sim_frames=0)
    w._unstable = lambda exc: window.Sandbox._unstable(w, exc)
    assert window.Sandbox._simulate(w) is None
    assert w.paused and "non-finite" in w.message and w.sim_frames == 0
    w._unstable(crushfx.UnstableError("the next frame's"))  # the worker's frame in flight
    assert capsys.readouterr().err.count("unstable: ") == 1
