"""dms.readers.base: the file checks every file reader makes first."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from dms.errors import DmsError
from dms.readers.base import check_file


def test_check_file(tmp_path: Path) -> None:
    with pytest.raises(DmsError, match="no such file"):
        check_file(tmp_path / "none.mp4")
    empty = tmp_path / "e.mp4"
    empty.write_bytes(b"")
    with pytest.raises(DmsError, match="empty file"):
        check_file(empty)
    ok = tmp_path / "ok.mp4"
    ok.write_bytes(b"x")
    check_file(ok)
    if os.geteuid() != 0:  # root reads anything
        ok.chmod(0)
        with pytest.raises(DmsError, match="permission denied"):
            check_file(ok)
