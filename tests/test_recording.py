"""bridge.recording: write recordings through the real recorders, read them back, compare with frames.csv."""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from bridge.cli.arguments import add_rerun_arguments
from bridge.cli.options import recording_config as config_from_args
from bridge.errors import BridgeError
from bridge.recording import (
    ControlRecorder,
    RecordingConfig,
    RecordingHost,
    VisionRecorder,
    layout,
)
from bridge.recording.control import step_row
from bridge.recording.images import blur_face
from bridge.recording.vision import event_text
from bridge.recording.worker import LogWorker
from dms.outputs import RunWriter, read_frames_csv
from dms.state.temporal import DriverEvent
from tests.recording_support import (
    NO_FACE_FRAMES,
    face_box,
    open_dataset,
    printed_entities,
    rrd_cli,
    sample_frames,
    scalar,
    synthetic_control,
    synthetic_face,
    synthetic_record,
    table,
    texts_of,
)

N_FRAMES = 60
N_STEPS = 80
REPO = Path(__file__).resolve().parents[1]


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return math.inf if mse == 0 else 10 * math.log10(255.0**2 / mse)


@pytest.fixture(scope="module")
def frames() -> list[np.ndarray]:
    return sample_frames(N_FRAMES)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory, frames: list[np.ndarray]) -> dict[str, object]:
    """One vision + one controller recorder (as in `hmvfas run`: parts with one id, merged by the host)."""
    out = tmp_path_factory.mktemp("rec")
    t0 = 1_750_000_000.0
    cfg = RecordingConfig(rrd_path=out / "run.rrd", queue_policy="block")
    with RecordingHost(cfg) as host, RunWriter(out / "dms") as writer:
        vision = VisionRecorder(host.child_config("vision"))
        control = ControlRecorder(host.child_config("control"))
        h, w = frames[0].shape[:2]
        for i, img in enumerate(frames):
            rec = synthetic_record(i, t0)
            writer.write(rec)
            vision.log(rec, img, synthetic_face(i, w, h))
            if i == 20:
                vision.log_events([DriverEvent("blink", 0.76, 0.84, 0.08, onset_frame=19)])
        for k in range(N_STEPS):
            if k == 50:  # as bridge.controller_node.StepDriver does: the event, then the step
                control.log_event("t=2.00 s: normal -> failsafe (estimate stale)", warn=True)
            control.log_step(synthetic_control(k, t0))
        vision.close()
        control.close()
        stats = (vision.stats, control.stats)
    return {"rrd": out / "run.rrd", "csv": out / "dms" / "frames.csv", "id": host.recording_id,
            "stats": stats, "dir": out}


def test_recording_verifies_and_lists_the_layout(run: dict[str, object]) -> None:
    rrd = Path(str(run["rrd"]))
    verify = rrd_cli("verify", str(rrd))
    assert verify.returncode == 0, verify.stderr
    assert "verified without error" in verify.stdout + verify.stderr
    assert not list(rrd.parent.glob("*.part.rrd")), "parts are removed after the merge"
    ents = printed_entities(rrd)
    expected = {"/" + p for p in (
        layout.IMAGE, layout.FACE_BOX, layout.FACE_LANDMARKS, layout.FACE_EYES, layout.FACE_MOUTH,
        layout.EFV, layout.EFV_LEFT, layout.EFV_RIGHT, layout.MFV, layout.H_F, layout.PERCLOS,
        layout.REACTION_TIME, layout.REACTION_CONFIDENCE, layout.VISION_EVENTS, layout.ETA, layout.A_DRIVER,
        layout.A_MACHINE, layout.A_APPLIED, layout.A_ACTUAL, layout.DESIRED_GAP, layout.SPEED,
        layout.LEAD_SPEED, layout.GAP, layout.E1, layout.E2,
        layout.CONTROL_EVENTS, f"{layout.GAINS}/xi1", f"{layout.VISION_LATENCY}/face",
        f"{layout.VISION_LATENCY}/capture_to_r",
    )}
    assert expected <= ents, sorted(expected - ents)
    vision_stats, control_stats = run["stats"]  # type: ignore[misc]
    assert vision_stats.items_dropped == 0 and vision_stats.errors == 0
    assert control_stats.handled == N_STEPS + 1 and control_stats.errors == 0


def test_one_recording_rows_per_timeline(run: dict[str, object]) -> None:
    with open_dataset(Path(str(run["rrd"]))) as ds:
        assert ds.segment_ids() == [run["id"]]  # both processes, one recording
        drv = table(ds, ["/driver/**"], "frame")
        assert len(drv) == N_FRAMES
        assert list(drv["frame"]) == list(range(N_FRAMES))
        img = table(ds, [f"/{layout.IMAGE}"], "frame")
        assert len(img) == N_FRAMES
        box = table(ds, [f"/{layout.FACE_BOX}"], "frame")
        assert set(box["frame"]) == set(range(N_FRAMES)) - NO_FACE_FRAMES
        src = table(ds, [f"/{layout.EFV}"], "source_time")
        assert len(src) == N_FRAMES - len(NO_FACE_FRAMES)
        ctl = table(ds, ["/control/**"], "sim_time")
        assert len(ctl) == N_STEPS
        wall = table(ds, [f"/{layout.EFV}", f"/{layout.GAP}"], "wall_time")
        # the shared axis carries both processes: 60 frames and 80 steps, 0.04 s apart on both
        efv_rows = wall[f"/{layout.EFV}:Scalars:scalars"].notna().sum()
        gap_rows = wall[f"/{layout.GAP}:Scalars:scalars"].notna().sum()
        assert (efv_rows, gap_rows) == (N_FRAMES - len(NO_FACE_FRAMES), N_STEPS)


def test_values_match_frames_csv(run: dict[str, object], frames: list[np.ndarray]) -> None:
    records = read_frames_csv(Path(str(run["csv"])))
    assert len(records) == N_FRAMES
    with open_dataset(Path(str(run["rrd"]))) as ds:
        drv = table(ds, ["/driver/**"], "frame").set_index("frame")
        box = table(ds, [f"/{layout.FACE_BOX}"], "frame").set_index("frame")
        img = table(ds, [f"/{layout.IMAGE}"], "frame").set_index("frame")
    for rec in records:
        for field, path in (("efv", layout.EFV), ("mfv", layout.MFV), ("h_f", layout.H_F),
                            ("perclos", layout.PERCLOS), ("reaction_time_s", layout.REACTION_TIME)):
            got = scalar(drv.loc[rec.frame_index, f"/{path}:Scalars:scalars"])
            want = getattr(rec, field)
            if want is None:
                assert math.isnan(got), (rec.frame_index, field)
            else:  # frames.csv keeps 6 significant digits
                assert got == pytest.approx(want, rel=1e-5), (rec.frame_index, field)
        assert scalar(drv.loc[rec.frame_index, f"/{layout.FACE_PRESENT}:Scalars:scalars"]) == rec.face_present
    h, w = frames[0].shape[:2]
    for i in (0, 17, 45):
        x0, y0, x1, y1 = face_box(i, w, h)
        centre = np.asarray(box.loc[i, f"/{layout.FACE_BOX}:Boxes2D:centers"][0])
        half = np.asarray(box.loc[i, f"/{layout.FACE_BOX}:Boxes2D:half_sizes"][0])
        np.testing.assert_allclose(centre, [(x0 + x1) / 2, (y0 + y1) / 2], atol=1e-3)
        np.testing.assert_allclose(half, [(x1 - x0) / 2, (y1 - y0) / 2], atol=1e-3)
    # the stored frame is a JPEG of the source frame (media type, decodes to the same picture)
    blob = np.asarray(img.loc[12, f"/{layout.IMAGE}:EncodedImage:blob"][0], dtype=np.uint8)
    assert img.loc[12, f"/{layout.IMAGE}:EncodedImage:media_type"][0] == "image/jpeg"
    decoded = cv2.imdecode(blob, cv2.IMREAD_COLOR)
    assert decoded.shape == frames[12].shape
    assert psnr(decoded, frames[12]) > 30.0


def test_event_log(run: dict[str, object]) -> None:
    with open_dataset(Path(str(run["rrd"]))) as ds:
        ev = table(ds, ["/events/**"], "wall_time")
    vis = [(t[0], lv[0]) for t, lv in zip(ev[f"/{layout.VISION_EVENTS}:TextLog:text"],
                                          ev[f"/{layout.VISION_EVENTS}:TextLog:level"], strict=True)
           if t is not None and not (isinstance(t, float))]
    texts = [t for t, _ in vis]
    assert texts[0] == "R unknown: calibrating"
    assert "R estimate available" in texts
    assert ("face lost: no face detected; R unknown: no_face", "WARN") in vis  # the reason code
    assert "face found; R estimate available" in texts
    assert "blink at 0.76 s lasting 80 ms (frame 19)" in texts
    ctl = texts_of(ev[f"/{layout.CONTROL_EVENTS}:TextLog:text"])
    assert ctl == ["t=2.00 s: normal -> failsafe (estimate stale)"]  # explicit event, not repeated


def test_no_frames_and_blur(tmp_path: Path, frames: list[np.ndarray]) -> None:
    h, w = frames[0].shape[:2]
    paths = {}
    for name, extra in (("noframes", {"frames": False}), ("blur", {"blur_faces": True})):
        cfg = replace(RecordingConfig(rrd_path=tmp_path / f"{name}.rrd", queue_policy="block"), **extra)
        with VisionRecorder(cfg) as rec:
            for i in range(6):
                rec.log(synthetic_record(i, 1e9), frames[i], synthetic_face(i, w, h))
        paths[name] = tmp_path / f"{name}.rrd"
    ents = printed_entities(paths["noframes"])
    assert f"/{layout.IMAGE}" not in ents and f"/{layout.FACE_BOX}" in ents and f"/{layout.EFV}" in ents
    with open_dataset(paths["blur"]) as ds:
        img = table(ds, [f"/{layout.IMAGE}"], "frame").set_index("frame")
    blob = np.asarray(img.loc[3, f"/{layout.IMAGE}:EncodedImage:blob"][0], dtype=np.uint8)
    got = cv2.cvtColor(cv2.imdecode(blob, cv2.IMREAD_COLOR), cv2.COLOR_BGR2GRAY).astype(np.float64)
    orig = cv2.cvtColor(frames[3], cv2.COLOR_BGR2GRAY).astype(np.float64)
    x0, y0, x1, y1 = (int(v) for v in face_box(3, w, h))
    detail = lambda a: float(cv2.Laplacian(a, cv2.CV_64F).var())  # noqa: E731
    assert detail(got[y0:y1, x0:x1]) < 0.1 * detail(orig[y0:y1, x0:x1])  # face detail gone
    assert psnr(got[: max(0, y0 - 30)], orig[: max(0, y0 - 30)]) > 28.0  # background kept


def test_blur_face_is_local_and_whole_frame_without_box(frames: list[np.ndarray]) -> None:
    img = frames[0]
    h, w = img.shape[:2]
    box = np.array([100.0, 80.0, 180.0, 180.0])
    out = blur_face(img, box)
    assert out is not img and np.array_equal(img, frames[0])  # input untouched
    np.testing.assert_array_equal(out[:50], img[:50])  # above box - 25 % margin: identical
    np.testing.assert_array_equal(out[:, 220:], img[:, 220:])
    assert not np.array_equal(out[80:180, 100:180], img[80:180, 100:180])
    whole = blur_face(img, None)
    assert psnr(whole, img) < psnr(out, img)  # everything blurred when no face was found


def test_worker_drops_instead_of_blocking() -> None:
    started, release = threading.Event(), threading.Event()
    seen: list[tuple[int, bool]] = []

    def handle(item: tuple[int, object]) -> None:
        started.set()
        release.wait(10)
        seen.append((item[0], item[1] is not None))

    worker: LogWorker[tuple[int, object]] = LogWorker(handle, maxsize=4, strip_image=lambda it: (it[0], None))
    assert worker.submit((0, "img"))
    assert started.wait(10)  # item 0 is being handled, the queue is empty
    # queue depths 0..3 are kept (at 2 and 3 without the image), the rest dropped
    kept = [worker.submit((i, "img")) for i in range(1, 9)]
    assert kept == [True] * 4 + [False] * 4
    assert worker.submit((99, "event"), droppable=False)  # events are never dropped
    release.set()
    worker.close()
    assert seen == [(0, True), (1, True), (2, True), (3, False), (4, False), (99, True)]
    s = worker.stats
    assert (s.submitted, s.handled, s.images_dropped, s.items_dropped) == (10, 6, 2, 4)


def test_ctrl_c_flushes_everything_accepted(tmp_path: Path) -> None:
    rrd = tmp_path / "int.rrd"
    child = subprocess.Popen([sys.executable, "-m", "tests.recording_child", "loop", "--rerun", str(rrd)],
                             cwd=REPO, stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None
    assert child.stdout.readline().strip() == "ready"
    time.sleep(0.8)
    child.send_signal(signal.SIGINT)
    out, _ = child.communicate(timeout=60)
    assert child.returncode == 130
    stats = json.loads(out.strip().splitlines()[-1])
    assert stats["submitted"] == stats["frames"] > 5
    assert stats["handled"] == stats["submitted"] - stats["items_dropped"]
    with open_dataset(rrd) as ds:
        drv = table(ds, [f"/{layout.FACE_PRESENT}"], "frame")  # logged on every frame
        img = table(ds, [f"/{layout.IMAGE}"], "frame")
    logged_frames = stats["handled"]
    assert len(drv) == logged_frames
    assert len(img) == logged_frames - stats["images_dropped"]


def test_two_processes_one_recording_via_cli_flags(tmp_path: Path) -> None:
    final = tmp_path / "both.rrd"
    with RecordingHost(RecordingConfig(rrd_path=final, frames=False)) as host:
        procs = [subprocess.Popen([sys.executable, "-m", "tests.recording_child", role,
                                   *host.child_argv(role)], cwd=REPO, stdout=subprocess.PIPE, text=True)
                 for role in ("vision", "control")]
        for p in procs:
            p.communicate(timeout=60)
            assert p.returncode == 0
    assert final.exists()
    ents = printed_entities(final)
    assert f"/{layout.IMAGE}" not in ents  # --no-frames passed on to the child
    with open_dataset(final) as ds:
        assert ds.segment_ids() == [host.recording_id]
        wall = table(ds, [f"/{layout.EFV}", f"/{layout.ETA}"], "wall_time")
        assert wall[f"/{layout.EFV}:Scalars:scalars"].notna().sum() == 20
        assert wall[f"/{layout.ETA}:Scalars:scalars"].notna().sum() == 30


def test_killed_process_part_is_salvaged(tmp_path: Path) -> None:
    final = tmp_path / "killed.rrd"
    with RecordingHost(RecordingConfig(rrd_path=final, frames=False)) as host:
        child = subprocess.Popen([sys.executable, "-m", "tests.recording_child", "loop",
                                  *host.child_argv("vision")], cwd=REPO, stdout=subprocess.PIPE, text=True)
        ctl = subprocess.run([sys.executable, "-m", "tests.recording_child", "control",
                              *host.child_argv("control")], cwd=REPO, timeout=60)
        assert ctl.returncode == 0
        assert child.stdout is not None and child.stdout.readline().strip() == "ready"
        time.sleep(1.0)
        child.kill()  # SIGKILL: no chance to close the part file
        child.communicate(timeout=30)
    assert final.exists() and not list(tmp_path.glob(".*.rrd")) and not list(tmp_path.glob("*.part.rrd"))
    assert rrd_cli("verify", str(final)).returncode == 0
    with open_dataset(final) as ds:
        assert ds.segment_ids() == [host.recording_id]
        assert len(table(ds, [f"/{layout.FACE_PRESENT}"], "frame")) > 0  # what the killed process wrote
        assert len(table(ds, [f"/{layout.ETA}"], "sim_time")) == 30


def test_flags_and_config() -> None:
    ap = argparse.ArgumentParser()
    add_rerun_arguments(ap)
    cfg = config_from_args(ap.parse_args(["--rerun", "out/x.rrd", "--no-frames", "--blur-faces",
                                          "--rerun-serve", "--rerun-web-port", "9100"]))
    assert cfg.rrd_path == Path("out/x.rrd") and not cfg.frames and cfg.blur_faces and cfg.serve
    assert cfg.serve_bind == "127.0.0.1" and cfg.web_port == 9100 and cfg.enabled
    assert not config_from_args(ap.parse_args([])).enabled
    for bad in (["--rerun", "x.txt"], ["--rerun-jpeg-quality", "101"], ["--rerun-queue", "1"],
                ["--rerun-web-port", "70000"]):
        with pytest.raises(BridgeError):
            config_from_args(ap.parse_args(bad))
    assert "--rerun-connect" not in ap.format_help()  # the parent's hidden flags


def test_disabled_recorder_is_a_no_op() -> None:
    rec = VisionRecorder(RecordingConfig())
    assert not rec.enabled and rec.log(synthetic_record(0, 1e9)) is False
    rec.close()


def test_event_text() -> None:
    ev = DriverEvent(kind="yawn", onset_s=3.0, offset_s=5.5, duration_s=2.5, onset_frame=75, peak=0.61)
    assert event_text(ev) == ("yawn at 3.00 s lasting 2500 ms (frame 75) peak 0.61", "WARN")
    blink = DriverEvent(kind="blink", onset_s=0.76, offset_s=0.84, duration_s=0.08)
    assert event_text(blink) == ("blink at 0.76 s lasting 80 ms", "INFO")


def test_step_row_shows_each_field_under_its_own_name() -> None:
    """Every controller entity's leaf is the message field it shows, with that field's value (one vocabulary)."""
    msg = synthetic_control(7, 1e9, failsafe_from=100)
    row = step_row(msg)
    scalars = {p: v for p, v in row.items() if not p.startswith(layout.GAINS + "/")}
    assert {p: getattr(msg, p.rsplit("/", 1)[1]) for p in scalars} == scalars
    assert {f"{layout.GAINS}/xi1", f"{layout.GAINS}/xi2"} <= set(row) and row[f"{layout.GAINS}/xi2"] == 0.5
    # 13 scalars: every numeric field of the message except seq and the two clocks
    assert len(scalars) == 13
    assert step_row(replace(msg, gains={"xi0": float("nan")}, reaction_time_s=None)).keys() == (
        scalars.keys() - {layout.CONTROL_R}
    )


def test_rerun_cli_is_the_wheel_binary() -> None:
    from bridge.recording.sinks import rerun_binary

    assert os.access(rerun_binary(), os.X_OK)
