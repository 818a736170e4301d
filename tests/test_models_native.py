"""The native operators (models/native.py, models/csrc/) against torch's own convolution with TFLite 'SAME'
padding written out explicitly and F.prelu, on every kernel ISA level this CPU runs; their input checks, the
networks with them switched on, the choice of level (``runnable_isas`` against /proc/cpuinfo, ``select_isa``,
``$HMVFAS_ISA``), and the fallback when they cannot be built."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from models import native
from models.layers import BlazeBlock, SameConv2d, tf_same_pad
from models.loading import load_model
from tests.model_support import kernel_level, random_blaze_block

ROOT = Path(__file__).resolve().parents[1]
LEVELS = native.runnable_isas()


pytestmark = pytest.mark.usefixtures("native_loaded")  # tests/conftest.py


def _reference(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, stride: int) -> torch.Tensor:
    """(N, C, S, S) -> (N, C, O, O) by F.pad with TFLite 'SAME' amounts + an unpadded depthwise F.conv2d."""
    before, after = tf_same_pad(x.shape[-1], 3, stride)
    return F.conv2d(F.pad(x, (before, after, before, after)), weight, bias, stride, groups=x.shape[1])


@pytest.mark.parametrize("stride", [1, 2])
@pytest.mark.parametrize(
    ("batch", "size", "channels"),
    [
        (1, 1, 16),  # one pixel: every tap but the centre is padding
        (1, 2, 8),
        (2, 3, 32),
        (1, 5, 3),  # channels below one vector: scalar tail only
        (3, 7, 28),  # 16 + 8 + 4: every code path of the channel loop
        (1, 12, 128),  # interior fast path, 128 channels
        (2, 13, 42),  # odd size: asymmetric padding on stride 2
        (1, 96, 16),  # FaceMesh's largest map
        (1, 16, 88),
        (1, 32, 64),
    ],
)
def test_native_depthwise_matches_torch_convolution(batch: int, size: int, channels: int, stride: int, isa: str):
    torch.manual_seed(size * 100 + channels + stride)
    conv = SameConv2d(channels, channels, 3, stride, size, groups=channels)
    with torch.no_grad():
        conv.conv.weight.uniform_(-1.0, 1.0)
        conv.conv.bias.uniform_(-1.0, 1.0)
    conv.refresh()
    assert native.native_capable(conv)
    x = torch.randn(batch, channels, size, size)
    rows = x.permute(0, 2, 3, 1).reshape(-1, channels).contiguous()
    with torch.inference_mode():
        got = conv.native_rows(rows)
        expected = _reference(x, conv.conv.weight, conv.conv.bias, stride)
    out = conv.out_size
    assert got.shape == (batch * out * out, channels)
    torch.testing.assert_close(got.view(batch, out, out, channels).permute(0, 3, 1, 2), expected, rtol=1e-5, atol=1e-5)


def test_native_operator_rejects_bad_inputs_with_one_line_errors():
    rows, taps, bias = torch.zeros(16, 8), torch.zeros(9, 8), torch.zeros(8)
    op = torch.ops.hmvfas.depthwise3x3
    cases = [
        ((rows.double(), taps, bias, 4, 1, 1, 4), "float32"),
        ((rows, torch.zeros(8, 8), bias, 4, 1, 1, 4), "taps"),
        ((rows, taps, torch.zeros(7), 4, 1, 1, 4), "bias"),
        ((rows, taps, bias, 3, 1, 1, 3), "size"),
        ((rows, taps, bias, 4, 3, 1, 2), "stride"),
        ((rows, taps, bias, 4, 1, 1, 9), "out_size"),
        ((rows.t(), taps, bias, 4, 1, 1, 4), "contiguous"),
    ]
    for args, word in cases:
        with pytest.raises(RuntimeError, match=word):
            op(*args)


@pytest.mark.parametrize(("rows", "channels"), [(1, 1), (5, 8), (7, 16), (33, 28), (300, 128), (2, 42)])
@pytest.mark.parametrize("relu", [False, True])
def test_native_bias_prelu_matches_torch_in_place(rows: int, channels: int, relu: bool, isa: str):
    gen = torch.Generator().manual_seed(rows * channels)
    x = torch.randn(rows, channels, generator=gen)
    bias = torch.randn(channels, generator=gen)
    slope = torch.zeros(channels) if relu else torch.randn(channels, generator=gen)
    expected = torch.relu(x + bias) if relu else F.prelu(x + bias, slope)
    storage = x.data_ptr()
    out = torch.ops.hmvfas.bias_prelu_(x, bias, slope)
    assert out.data_ptr() == storage  # in place
    torch.testing.assert_close(x, expected, rtol=1e-6, atol=1e-6)


def test_native_bias_prelu_rejects_bad_inputs():
    op = torch.ops.hmvfas.bias_prelu_
    for args, word in [
        ((torch.zeros(4, 8).t(), torch.zeros(4), torch.zeros(4)), "contiguous"),
        ((torch.zeros(4, 8), torch.zeros(7), torch.zeros(8)), "bias"),
        ((torch.zeros(4, 8, dtype=torch.float64), torch.zeros(8), torch.zeros(8)), "float32"),
    ]:
        with pytest.raises(RuntimeError, match=word):
            op(*args)


@pytest.mark.parametrize(
    ("cin", "cout", "stride", "size", "act", "consume"),
    [(16, 16, 1, 12, "prelu", True), (16, 16, 2, 12, "relu", False), (24, 28, 1, 9, "relu", False)],
)
def test_native_blaze_block_equals_torch_block(
    cin: int, cout: int, stride: int, size: int, act: str, consume: bool, isa: str
):
    plain = random_blaze_block(cin, cout, stride, size, act, consume, seed=7)
    fast = BlazeBlock(cin, cout, stride, size, act, consume_input=consume)
    fast.load_state_dict(plain.state_dict())
    assert native.enable(fast).available and fast.native and fast.dw.native
    x = torch.randn(2, cin, size, size).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        torch.testing.assert_close(fast(x), plain(x), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("key", ["blazeface_short", "facemesh", "iris_landmark"])
def test_enabled_networks_equal_torch_operators(key: str, isa: str):
    """Every 3x3 depthwise layer of the real networks switches to the native operator; outputs are unchanged
    to float rounding (max relative difference < 1e-5 of the output range)."""
    size, batch = {"blazeface_short": (128, 1), "facemesh": (192, 1), "iris_landmark": (64, 2)}[key]
    plain, fast = load_model(key), load_model(key)
    status = native.enable(fast)
    assert status.available
    capable = [m for m in fast.modules() if hasattr(m, "native") and (not isinstance(m, SameConv2d) or m.depthwise)]
    assert capable and all(m.native for m in capable)
    assert not any(getattr(m, "native", False) for m in plain.modules())
    x = torch.rand(batch, 3, size, size, generator=torch.Generator().manual_seed(5))
    x = x.contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        for a, b in zip(plain(x), fast(x), strict=True):
            scale = float(b.abs().max())
            assert float((a - b).abs().max()) <= 1e-5 * max(scale, 1.0)


def test_enable_leaves_model_unchanged_when_unavailable(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setattr(
        native, "ensure_loaded", lambda build_if_missing=True, background=False: native.NativeStatus(False, "no g++")
    )
    model = load_model("facemesh")
    status = native.enable(model)
    assert status == native.NativeStatus(False, "no g++")
    assert not any(getattr(m, "native", False) for m in model.modules())


def test_cache_dir_follows_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path):
    monkeypatch.setenv("HMVFAS_CACHE_DIR", str(tmp_path / "c"))
    assert native.cache_dir() == tmp_path / "c"
    path = native.library_path()
    assert path.parent.parent == tmp_path / "c" / "native"
    assert path.name == f"hmvfas_native_{native.build_key()}.so"
    monkeypatch.delenv("HMVFAS_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert native.cache_dir() == tmp_path / "x" / "hmvfas"


def test_without_a_compiler_the_face_networks_fall_back_and_say_so(tmp_path: Path):
    """A fresh process with an empty cache and a failing compiler: the build starts in the background (one
    line) while the networks run on torch's operators, fails (one line), and the landmarks are this
    process's native networks' ones."""
    from models.pipeline import TorchBackend

    x = np.random.default_rng(6).random((1, 192, 192, 3), dtype=np.float32)
    np.save(tmp_path / "x.npy", x)
    code = (
        "import numpy as np, sys; from models import native; from models.pipeline import TorchBackend; "
        f"b = TorchBackend('cpu'); lm, p = b.mesh(np.load(r'{tmp_path / 'x.npy'}')); "
        f"np.save(r'{tmp_path / 'lm.npy'}', lm); done = native.wait_for_build(240); "
        "print(b.native_status.available, done is not None and done.available, 'background' in "
        "b.native_status.reason)"
    )
    env = {**os.environ, "HMVFAS_CACHE_DIR": str(tmp_path / "cache"), "CXX": "/bin/false", "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT, timeout=300, check=False
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == "False False True"
    # two networks, one build attempt and one line saying why
    assert proc.stderr.count("native CPU kernels unavailable") == 1, proc.stderr
    assert proc.stderr.count("building the native CPU kernels") == 1, proc.stderr
    fast = TorchBackend("cpu")
    assert fast.native_status.available
    np.testing.assert_allclose(np.load(tmp_path / "lm.npy"), fast.mesh(x)[0], rtol=0, atol=1e-3)


@pytest.mark.parametrize(
    ("cin", "mid", "cout", "size", "down", "consume"),
    [
        (64, 32, 64, 8, False, True),
        (64, 64, 128, 8, True, False),
        (128, 64, 128, 4, True, False),
        (16, 8, 16, 2, False, False),
    ],
)
def test_fused_iris_block_equals_torch_block(
    cin: int, mid: int, cout: int, size: int, down: bool, consume: bool, isa: str
):
    """The fused ``hmvfas::iris_block`` (down-sampling, widening, per-sample GEMMs on 2x2 and 4x4 maps) against
    the same block on torch's operators."""
    from models.irisnet import IrisBlock

    torch.manual_seed(11)
    plain = IrisBlock(cin, mid, cout, size, down, consume_input=consume)
    with torch.no_grad():
        for p in plain.parameters():
            p.uniform_(-0.5, 0.5)
    plain.dw.refresh()
    fast = IrisBlock(cin, mid, cout, size, down, consume_input=consume)
    fast.load_state_dict(plain.state_dict())
    assert native.enable(fast).available and fast.native and fast.dw.native
    rows = torch.randn(3 * size * size, cin)
    with torch.inference_mode():
        expected = plain.rows(rows.clone())
        got = fast.rows(rows.clone())
        torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
        assert fast._native_args is not None  # the gathered arguments are cached ...
        fast.load_state_dict(plain.state_dict())
        assert fast._native_args is None  # ... and dropped when weights are loaded


def test_fused_block_checks_its_input():
    block = random_blaze_block(16, 16, 1, 4, "relu", False, seed=1)
    assert native.enable(block).available
    with torch.inference_mode(), pytest.raises(RuntimeError, match="rows are not N maps of size"):
        block.rows(torch.zeros(15, 16))


V2 = {"cx16", "lahf_lm", "popcnt", "pni", "sse4_1", "sse4_2", "ssse3"}
V3 = V2 | {"avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave"}
V4 = V3 | {"avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"}


@pytest.mark.parametrize(
    ("machine", "flags", "level"),
    [
        ("x86_64", V4 | {"avx512_fp16"}, "x86-64-v4"),
        ("x86_64", V4 - {"avx512vl"}, "x86-64-v3"),  # one AVX-512 extension short of v4
        ("x86_64", V3, "x86-64-v3"),
        ("x86_64", V4 - {"movbe"}, "x86-64-v2"),  # a level needs every earlier level's flags
        ("x86_64", V2, "x86-64-v2"),
        ("x86_64", set(), "x86-64"),  # unreadable flags: the baseline
        ("aarch64", set(), "armv8-a"),
        ("riscv64", set(), ""),
    ],
)
def test_isa_level_from_cpu_flags(machine: str, flags: set[str], level: str):
    assert native.isa_level(machine, frozenset(flags)) == level


def test_build_is_portable_not_native():
    flags = native.compile_flags()
    assert not any("native" in f for f in flags)
    assert native.compile_flags("x86-64-v3") == ("-O3", "-march=x86-64-v3")
    assert native.compile_flags("") == ("-O3",)
    # the library as a whole targets the architecture's baseline; its wider kernels are chosen at load
    assert native.compile_flags("x86-64-v3") != flags
    assert flags == (("-O3", "-march=x86-64") if native.kernel_levels() == native.X86_KERNEL_LEVELS else flags)


def test_default_backends_use_no_deprecated_api():
    """Building and running the default networks warns about nothing (TorchScript is gone: its deprecation
    warnings used to be silenced), and no source on the default path calls TorchScript or silences warnings."""
    import warnings

    from models.iris import TorchIrisBackend
    from models.pipeline import TorchBackend

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        backend, iris = TorchBackend("cpu"), TorchIrisBackend("cpu")
        backend.detector(np.zeros((1, 128, 128, 3), np.float32))
        backend.mesh(np.zeros((1, 192, 192, 3), np.float32))
        iris.iris(np.zeros((2, 64, 64, 3), np.float32))
    assert backend.native_status.available and iris.native_status.available
    for package in ("models", "dms"):
        for path in sorted((ROOT / package).rglob("*.py")):
            text = path.read_text()
            assert "torch.jit" not in text and 'simplefilter("ignore")' not in text, path


def test_runnable_levels_agree_with_the_cpu_flags():
    """The loaded library's own answer (cpuid through __builtin_cpu_supports) is the list /proc/cpuinfo's flags
    give, best first, ending in the portable baseline; the best is active at load unless $HMVFAS_ISA chose another
    (checked in a fresh process: in this one the face-path choice of earlier tests may have switched the level)."""
    flags_level = native.isa_level()
    expected = {
        "x86-64-v4": ("x86-64-v4", "x86-64-v3", "x86-64"),
        "x86-64-v3": ("x86-64-v3", "x86-64"),
        "x86-64-v2": ("x86-64",),
        "x86-64": ("x86-64",),
    }.get(flags_level, native.kernel_levels())
    forced = os.environ.get(native.ISA_ENV, "").strip()
    if forced in expected:  # $HMVFAS_ISA hides the levels above it: this CPU runs as one of that level would
        expected = expected[expected.index(forced) :]
    assert native.is_loaded()
    assert native.runnable_isas() == expected
    code = "from models import native; assert native.ensure_loaded(False).available; print(native.active_isa())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == os.environ.get(native.ISA_ENV, expected[0])


def test_select_isa_switches_and_rejects_levels_with_one_line():
    before = native.active_isa()
    for level in LEVELS:
        with kernel_level(level):
            assert native.active_isa() == level
    assert native.active_isa() == before
    for bad, why in [("x86-64-v9", "not a kernel level"), ("armv8-a", "not a kernel level"), ("", "not a kernel")]:
        if bad in LEVELS:
            continue
        with pytest.raises(ValueError, match=why) as info:
            native.select_isa(bad)
        assert "\n" not in str(info.value)
    if "x86-64-v4" not in LEVELS and native.kernel_levels() == native.X86_KERNEL_LEVELS:
        with pytest.raises(ValueError, match="not a level this CPU runs"):
            native.select_isa("x86-64-v4")
    assert native.active_isa() == before


def _status_in_fresh_process(isa: str) -> subprocess.CompletedProcess[str]:
    code = (
        "from models import native; s = native.ensure_loaded(build_if_missing=False); "
        "print(s.available, native.active_isa(), s.reason, sep='|')"
    )
    env = {**os.environ, native.ISA_ENV: isa, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT, timeout=300, check=False
    )


@pytest.mark.parametrize("level", LEVELS[1:])
def test_isa_environment_forces_a_level_at_load(level: str):
    proc = _status_in_fresh_process(level)
    assert proc.returncode == 0, proc.stderr[-2000:]
    available, active, reason = proc.stdout.strip().split("|")
    assert (available, active) == ("True", level)
    assert f"kernels {level}" in reason


def test_invalid_isa_environment_says_so_in_one_line_and_falls_back():
    proc = _status_in_fresh_process("x86-64-v7")
    assert proc.returncode == 0, proc.stderr[-2000:]
    available, active, reason = proc.stdout.strip().split("|")
    assert available == "False" and "HMVFAS_ISA=x86-64-v7" in reason
    lines = [ln for ln in proc.stderr.splitlines() if "native CPU kernels unavailable" in ln]
    assert len(lines) == 1 and "HMVFAS_ISA=x86-64-v7" in lines[0] and "hmvfas: hmvfas" not in proc.stderr
