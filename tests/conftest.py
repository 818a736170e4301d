"""Fixtures shared by the tests of the native kernels and the networks on them."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from models import native
from tests.model_support import kernel_level


@pytest.fixture(scope="module")
def native_loaded() -> None:
    """The native kernels loaded (built when missing). CI machines have g++ and ninja: they must build there, so a
    failed build fails the test rather than skipping it."""
    status = native.ensure_loaded()
    assert status.available, status.reason


@pytest.fixture(params=native.runnable_isas())
def isa(request: pytest.FixtureRequest) -> Iterator[str]:
    """Each kernel level this CPU runs (none above ``$HMVFAS_ISA``), selected for the test, the previous level
    restored after it."""
    with kernel_level(request.param) as level:
        yield level
