"""Provenance: every summary.json says what produced it, checked against independent measurements (hashlib on the
files themselves, the installed package versions, the TOML and --set given), and ``hmvfas info`` prints it."""

from __future__ import annotations

import hashlib
import json
from importlib import metadata
from pathlib import Path

import pytest

from bridge.cli import main as cli_main
from control.infra.provenance import (
    HEAD_BYTES,
    Invocation,
    build_provenance,
    changed_settings,
    file_identity,
    find_summaries,
)

ROOT = Path(__file__).resolve().parents[1]
CLIP = ROOT / "sample_videos" / "bbaf2n.mpg"
WEIGHTS = ROOT / "models" / "weights"


def test_builder_is_pure_and_names_what_changed(tmp_path: Path) -> None:
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text("[a]\nx = 2\n")
    block = build_provenance(
        Invocation("dms", str(cfg_file), ("b.y=[1, 2]",)),
        config={"a": {"x": 2, "z": "k"}, "b": {"y": (1, 2)}},
        defaults={"a": {"x": 1, "z": "k"}, "b": {"y": (0,)}},
        inputs=[{"path": "/v.mp4"}],
        models=[{"name": "m", "sha256": "00"}],
        extra={"face_path": {"kernels": "avx512"}},
        runtime={"python": "3.x"},
        created_utc="2026-01-01T00:00:00Z",
        version="9.9",
    )
    again = build_provenance(
        Invocation("dms", str(cfg_file), ("b.y=[1, 2]",)),
        config={"a": {"x": 2, "z": "k"}, "b": {"y": (1, 2)}},
        defaults={"a": {"x": 1, "z": "k"}, "b": {"y": (0,)}},
        inputs=[{"path": "/v.mp4"}],
        models=[{"name": "m", "sha256": "00"}],
        extra={"face_path": {"kernels": "avx512"}},
        runtime={"python": "3.x"},
        created_utc="2026-01-01T00:00:00Z",
        version="9.9",
    )
    assert block == again and json.loads(json.dumps(block)) == block  # deterministic, JSON as it is
    assert block["config_changed"] == {"a.x": {"value": 2, "default": 1}, "b.y": {"value": [1, 2], "default": [0]}}
    assert block["config_file"] == {
        "given": str(cfg_file),
        "path": str(cfg_file),
        "sha256": hashlib.sha256(b"[a]\nx = 2\n").hexdigest(),
    }
    assert block["overrides"] == ["b.y=[1, 2]"] and block["face_path"] == {"kernels": "avx512"}
    assert (block["hmvfas_version"], block["command"], block["created_utc"]) == ("9.9", "dms", "2026-01-01T00:00:00Z")
    with pytest.raises(ValueError, match="replace a standard key"):
        build_provenance(Invocation("x"), config={}, extra={"inputs": []}, runtime={}, created_utc="t", version="v")
    assert changed_settings({"t": {"k": 1.0}}, {"t": {"k": 1.0}}) == {}


def test_file_identity_hashes_the_first_mib(tmp_path: Path) -> None:
    big = tmp_path / "big.bin"
    blob = bytes(range(256)) * (6 * 1024)  # 1.5 MiB
    big.write_bytes(blob)
    ident = file_identity(big, frame_count=12)
    assert ident["size_bytes"] == len(blob) == 1536 * 1024
    assert (
        ident["sha256_first_mib"] == hashlib.sha256(blob[:HEAD_BYTES]).hexdigest() != hashlib.sha256(blob).hexdigest()
    )
    assert ident["frame_count"] == 12 and ident["path"] == str(big)
    folder = tmp_path / "imgs"
    folder.mkdir()
    (folder / "b.png").write_bytes(b"12345")
    (folder / "a.png").write_bytes(b"12")
    f = file_identity(folder)
    assert (f["kind"], f["files"], f["size_bytes"]) == ("folder", 2, 7)
    assert f["sha256_listing"] == hashlib.sha256(b"a.png\t2\nb.png\t5\n").hexdigest()
    assert file_identity(tmp_path / "missing")["error"] == "No such file or directory"


@pytest.fixture(scope="module")
def dms_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("prov")
    cfg = d / "my.toml"
    cfg.write_text("[pipeline]\ncheckpoint_s = 5.0\n")
    out = d / "out"
    argv = ["dms", str(CLIP), "--out", str(out), "--config", str(cfg), "--set", "face.max_faces=2"]
    assert cli_main([*argv, "--format", "parquet", "--landmarks", "--max-frames", "6"]) == 0
    return out


def test_dms_summary_says_what_produced_it(dms_out: Path) -> None:
    import numpy
    import torch

    summary = json.loads((dms_out / "summary.json").read_text())
    prov = summary["provenance"]
    assert list(summary)[-1] == "provenance"  # after the results, not before them
    assert prov["command"] == "dms" and prov["hmvfas_version"] == metadata.version("hmvfas")
    assert prov["config_file"]["sha256"] == hashlib.sha256(b"[pipeline]\ncheckpoint_s = 5.0\n").hexdigest()
    assert prov["overrides"] == ["face.max_faces=2"]
    assert prov["config_changed"] == {
        "pipeline.checkpoint_s": {"value": 5.0, "default": 2.0},
        "face.max_faces": {"value": 2, "default": 4},
    }
    assert prov["config"]["face"]["landmark_model"] == "attention"
    (video,) = prov["inputs"]
    blob = CLIP.read_bytes()
    assert video["path"] == str(CLIP) and video["size_bytes"] == len(blob) == CLIP.stat().st_size
    assert video["sha256_first_mib"] == hashlib.sha256(blob[:HEAD_BYTES]).hexdigest()
    assert video["frame_count"] == 75  # the container's announcement (bbaf2n: 75 frames)
    # the weight files that ran: their real hashes, computed here from the files
    assert [m["name"] for m in prov["models"]] == ["blazeface_short", "attention_mesh"]
    for m in prov["models"]:
        assert m["sha256"] == hashlib.sha256((WEIGHTS / m["file"]).read_bytes()).hexdigest()
    pkgs = prov["runtime"]["packages"]
    assert pkgs["numpy"] == numpy.__version__ and pkgs["torch"] == torch.__version__


def test_parquet_files_describe_themselves(dms_out: Path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    from dms.columnar import file_metadata

    summary = json.loads((dms_out / "summary.json").read_text())
    frames = file_metadata(dms_out / "frames.parquet")
    assert frames["format"] == "frames/1" and frames["version"] == metadata.version("hmvfas")
    assert frames["provenance"] == summary["provenance"]
    cols = frames["columns"]
    assert cols["timestamp_s"]["unit"] == "s" and cols["latency_ms"]["unit"] == "ms"
    assert cols["yaw_deg"]["unit"] == "deg" and cols["perclos"]["unit"] == "1" and cols["face_present"]["unit"] == ""
    assert cols["reaction_time_s"]["description"] == "estimated driver reaction time R, s; None = unknown"
    assert cols["frame_index"]["description"] == "0-based decoded-frame index in the source"
    assert all(c["description"] for c in cols.values()), [n for n, c in cols.items() if not c["description"]]
    marks = file_metadata(dms_out / "landmarks.parquet")
    assert marks["format"] == "landmarks/2" and marks["columns"]["landmarks_px"]["unit"] == "px"
    table = pq.read_table(dms_out / "landmarks.parquet")
    pa = pytest.importorskip("pyarrow")
    for name, size in (("landmarks_px", 3), ("iris_px", 2)):
        point = table.schema.field(name).type.value_type  # list<fixed_size_list<float32, size>>
        assert pa.types.is_fixed_size_list(point) and point.list_size == size and point.value_type == pa.float32()
    first = table.column("landmarks_px")[0].as_py()
    assert len(first) == table.column("landmark_count")[0].as_py() == 478 and all(len(p) == 3 for p in first)


def test_hmvfas_info_prints_it(dms_out: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["info", str(dms_out)]) == 0
    text = capsys.readouterr().out
    prov = json.loads((dms_out / "summary.json").read_text())["provenance"]
    assert text.startswith("summary.json:\n")
    assert f"  produced by: hmvfas {prov['hmvfas_version']} `dms` at {prov['created_utc']}" in text
    assert "  overrides:   --set face.max_faces=2" in text and "    face.max_faces = 2 (default 4)" in text
    assert f"  input:       {CLIP} ({CLIP.stat().st_size} bytes, sha256(first MiB) " in text and "75 frames)" in text
    assert "  model:       attention_mesh attention_mesh.safetensors sha256 " in text
    assert cli_main(["info", str(dms_out / "summary.json"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"summary.json": prov}
    assert cli_main(["info", str(dms_out / "nothing")]) == 2
    assert "hmvfas info: error: no such output folder or file" in capsys.readouterr().err


def test_simulate_and_scenarios_summaries_carry_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sim = tmp_path / "sim"
    argv = ["simulate", "--controller", "pid", "--reaction-time", "1.2", "--no-plots", "--out", str(sim)]
    assert cli_main([*argv, "--set", "sim.duration_s=5"]) == 0
    summary = json.loads((sim / "summary.json").read_text())
    assert len(summary["runs"]) == 1 and summary["provenance"]["command"] == "simulate"
    assert summary["provenance"]["config_changed"] == {"sim.duration_s": {"value": 5.0, "default": 100.0}}
    assert summary["provenance"]["models"] == []
    capsys.readouterr()
    assert cli_main(["info", str(sim)]) == 0
    assert "    sim.duration_s = 5.0 (default 100.0)" in capsys.readouterr().out


def test_find_summaries_of_a_run_folder(tmp_path: Path) -> None:
    for rel in ("summary.json", "control/summary.json", "vision/summary.json", "b/c/d/e/summary.json"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("{}")
    (tmp_path / ".hidden").mkdir()
    (tmp_path / ".hidden" / "summary.json").write_text("{}")
    got = [p.relative_to(tmp_path).as_posix() for p in find_summaries(tmp_path)]
    assert got == ["summary.json", "control/summary.json", "vision/summary.json"]  # 3 levels, no hidden
