"""learner/torch_file.py writes, without torch, what torch.load(weights_only=True) reads as
torch.save's file of the same data."""

from __future__ import annotations

import math
import struct
import zipfile

import numpy as np
import pytest
import torch

from learner import torch_file
from learner.dqn import as_arrays, as_tensors


def payload() -> dict:
    rng = np.random.default_rng(3)
    return {"magic": "auv-sil learner checkpoint", "version": 4, "negative": -5, "int32_edge": -(2**31),
            "pcg_state": 2**127 + 12345, "big_negative": -(2**70), "x": 0.1, "not_a_number": float("nan"),
            "yes": True, "no": False, "none": None, "empty_list": [], "empty_dict": {}, "text": "é ü ✓",
            "nested": [{"ids": np.arange(5, dtype=np.int64)}, ["a", 1.5]],
            "weights": rng.standard_normal((64, 2)).astype(np.float32), "judged": rng.random(10) > 0.5,
            "no_rows": np.zeros((0, 2), np.float32), "doubles": rng.standard_normal(3),
            "transposed": rng.standard_normal((3, 4)).astype(np.float32).T, "numpy_int": np.int64(7)}


def same(ours, theirs) -> bool:
    if isinstance(theirs, np.ndarray):
        return isinstance(ours, np.ndarray) and ours.dtype == theirs.dtype and np.array_equal(ours, theirs)
    if isinstance(theirs, dict):
        return ours.keys() == theirs.keys() and all(same(ours[k], theirs[k]) for k in theirs)
    if isinstance(theirs, list):
        return isinstance(ours, list) and len(ours) == len(theirs) and all(map(same, ours, theirs))
    if isinstance(theirs, float) and math.isnan(theirs):
        return isinstance(ours, float) and math.isnan(ours)
    return type(ours) is type(theirs) and ours == theirs


def test_torch_load_reads_what_torch_file_writes_as_what_torch_save_wrote(tmp_path):
    data = payload()
    torch_file.save(data, tmp_path / "ours.pt")
    torch.save(as_tensors({k: np.ascontiguousarray(v) if isinstance(v, np.ndarray) else v
                           for k, v in data.items() if k != "numpy_int"}), tmp_path / "theirs.pt")
    ours = as_arrays(torch.load(tmp_path / "ours.pt", weights_only=True))
    theirs = as_arrays(torch.load(tmp_path / "theirs.pt", weights_only=True))
    assert ours.pop("numpy_int") == 7
    assert same(ours, theirs)
    assert same(ours, {k: v for k, v in data.items() if k != "numpy_int"})


def test_every_record_is_stored_and_64_byte_aligned_as_torch_save_writes_them(tmp_path):
    torch_file.save(payload(), tmp_path / "ours.pt")
    raw = (tmp_path / "ours.pt").read_bytes()
    with zipfile.ZipFile(tmp_path / "ours.pt") as archive:
        assert archive.testzip() is None
        entries = archive.infolist()
    assert {e.filename.split("/")[0] for e in entries} == {"ours"}
    for entry in entries:
        assert entry.compress_type == zipfile.ZIP_STORED
        name_length, extra_length = struct.unpack_from("<HH", raw, entry.header_offset + 26)
        assert (entry.header_offset + 30 + name_length + extra_length) % 64 == 0, entry.filename


@pytest.mark.parametrize("value", [{1: 2}, b"bytes", np.zeros(2, dtype=np.complex64), object(),
                                   np.zeros(2, dtype=">f4")])
def test_what_a_checkpoint_cannot_hold_is_refused(tmp_path, value):
    with pytest.raises(TypeError):
        torch_file.save({"value": value}, tmp_path / "bad.pt")
