"""A file that is not an .npz archive given as a net is named as such, without numpy's
advice to unpickle it (`nnwarp.nn.netfile`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nnwarp.cli import main
from nnwarp.errors import NetFileError
from nnwarp.nn.netfile import load_net


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        (b"junk\n", "it is not a zip archive"),
        (b"", "it is empty"),
        (b"PK\x03\x04 truncated", "not a valid .npz network file"),
    ],
)
def test_not_an_npz_is_named_and_never_offered_unpickling(tmp_path, content, reason):
    path = tmp_path / "junk.npz"
    path.write_bytes(content)
    with pytest.raises(NetFileError) as info:
        load_net(path)
    message = str(info.value)
    assert message.startswith(f"{path}: not a valid .npz network file") and reason in message
    assert "pickle" not in message


def test_a_bare_npy_named_npz_is_still_named_as_one(tmp_path):
    path = tmp_path / "one.npz"
    with open(path, "wb") as fh:
        np.save(fh, np.zeros(3))
    with pytest.raises(NetFileError, match="holds a single .npy array"):
        load_net(path)


def test_cli_says_the_net_file_is_not_valid(tmp_path, capsys):
    junk = tmp_path / "junk.npz"
    junk.write_text("this is text\n")
    argv = ["evaluate", "--quick", "--quiet", "--net", str(junk), "--out", str(tmp_path / "e")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert (
        err == f"nnwarp: error: {junk}: not a valid .npz network file (it is not a zip archive)\n"
    )
    assert not Path(tmp_path / "e").exists()
