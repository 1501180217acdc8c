"""Write plain data with numpy arrays as a file `torch.load(weights_only=True)` reads, without
importing torch.

torch takes ~0.7 s of CPU to import, and a learner imported it only to write its checkpoints (and
draw its first weights: learner/dqn.py does that in numpy now). A run's checkpoint is torch's zip
format (learner/checkpoint.py): a folder holding `data.pkl` (a protocol-2 pickle in which each
tensor is `torch._utils._rebuild_tensor_v2` of a persistent storage id), one `data/<key>` record per
tensor's bytes, and `version`, `byteorder`. We write those opcodes ourselves, for the types a
checkpoint holds: dict, list, str, int, float, bool, None and C-ordered numpy arrays of the dtypes
below; anything else is a TypeError. No memo is written (torch's reader needs none). Records are
stored (not compressed) and 64-byte aligned, as torch.save writes them.
tests/test_checkpoint.py reads what this writes with torch.load and compares it with torch.save's.
"""

from __future__ import annotations

import os
import struct
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

STORAGES = {np.dtype(np.float32): "FloatStorage", np.dtype(np.float64): "DoubleStorage",
            np.dtype(np.int64): "LongStorage", np.dtype(np.int32): "IntStorage", np.dtype(np.int16): "ShortStorage",
            np.dtype(np.int8): "CharStorage", np.dtype(np.uint8): "ByteStorage", np.dtype(np.bool_): "BoolStorage",
            np.dtype(np.float16): "HalfStorage"}
"""numpy dtype -> the torch storage type of a tensor of it (little-endian hosts)."""

ALIGNMENT = 64  # torch.save aligns each record's bytes so that a reader may map them


class _Pickle:
    """Protocol-2 opcodes of one payload, and the arrays its storages refer to."""

    def __init__(self) -> None:
        self.out: list[bytes] = [b"\x80\x02"]  # PROTO 2
        self.arrays: list[np.ndarray] = []

    def text(self, value: str) -> None:
        raw = value.encode("utf-8", "surrogatepass")
        self.out.append(b"X" + struct.pack("<I", len(raw)) + raw)  # BINUNICODE

    def value(self, value: Any) -> None:
        out = self.out
        if value is None:
            out.append(b"N")
        elif value is True or value is False:
            out.append(b"\x88" if value else b"\x89")  # NEWTRUE / NEWFALSE
        elif isinstance(value, (int, np.integer)):
            self.integer(int(value))
        elif isinstance(value, (float, np.floating)):
            out.append(b"G" + struct.pack(">d", float(value)))  # BINFLOAT
        elif isinstance(value, str):
            self.text(value)
        elif isinstance(value, np.ndarray):
            self.tensor(value)
        elif isinstance(value, dict):
            out.append(b"}")  # EMPTY_DICT
            if value:
                out.append(b"(")  # MARK
                for key, item in value.items():
                    if not isinstance(key, str):
                        raise TypeError(f"checkpoint keys must be strings, got {key!r}")
                    self.text(key)
                    self.value(item)
                out.append(b"u")  # SETITEMS
        elif isinstance(value, (list, tuple)):
            if isinstance(value, tuple):
                out.append(b"(")
                for item in value:
                    self.value(item)
                out.append(b"t")  # TUPLE
                return
            out.append(b"]")  # EMPTY_LIST
            if value:
                out.append(b"(")
                for item in value:
                    self.value(item)
                out.append(b"e")  # APPENDS
        else:
            raise TypeError(f"a checkpoint holds no {type(value).__name__} ({value!r:.60})")

    def integer(self, value: int) -> None:
        if 0 <= value < 1 << 8:
            self.out.append(b"K" + bytes([value]))  # BININT1
        elif 0 <= value < 1 << 16:
            self.out.append(b"M" + struct.pack("<H", value))  # BININT2
        elif -(1 << 31) <= value < 1 << 31:
            self.out.append(b"J" + struct.pack("<i", value))  # BININT
        else:  # LONG1: little-endian two's complement, as pickle.encode_long writes it
            raw = value.to_bytes((value.bit_length() + 8) // 8, "little", signed=True)
            self.out.append(b"\x8a" + bytes([len(raw)]) + raw)

    def tensor(self, array: np.ndarray) -> None:
        storage = STORAGES.get(array.dtype)
        if storage is None or array.dtype.byteorder == ">":
            raise TypeError(f"a checkpoint holds no arrays of dtype {array.dtype}")
        array = np.ascontiguousarray(array)
        key = str(len(self.arrays))
        self.arrays.append(array)
        out = self.out
        out.append(b"ctorch._utils\n_rebuild_tensor_v2\n(")  # GLOBAL, MARK: its arguments
        out.append(b"(")  # the persistent id: ('storage', type, key, 'cpu', numel)
        self.text("storage")
        out.append(f"ctorch\n{storage}\n".encode())
        self.text(key)
        self.text("cpu")
        self.integer(array.size)
        out.append(b"tQ")  # TUPLE, BINPERSID
        self.integer(0)  # storage offset
        strides = [s // array.itemsize for s in array.strides] if array.size else _c_strides(array.shape)
        self.value(tuple(array.shape))
        self.value(tuple(strides))
        out.append(b"\x89ccollections\nOrderedDict\n)R")  # requires_grad False, OrderedDict() (hooks)
        out.append(b"tR")  # TUPLE, REDUCE


def _c_strides(shape: tuple[int, ...]) -> list[int]:
    strides, step = [], 1
    for size in reversed(shape):
        strides.append(step)
        step *= max(size, 1)
    return strides[::-1]


def save(payload: Any, path: str | Path) -> None:
    """Write `payload` to `path` in torch's zip format (see the module docstring)."""
    path = Path(path)
    pickled = _Pickle()
    pickled.value(payload)
    pickled.out.append(b".")  # STOP
    folder = path.name.rsplit(".", 1)[0] if "." in path.name else path.name
    records = [("data.pkl", b"".join(pickled.out)), (".format_version", b"1"),
               (".storage_alignment", str(ALIGNMENT).encode()), ("byteorder", b"little")]
    records += [(f"data/{i}", array.tobytes()) for i, array in enumerate(pickled.arrays)]
    records += [("version", b"3\n"), (".data/serialization_id", os.urandom(20).hex().encode())]
    with open(path, "wb") as f, zipfile.ZipFile(f, "w", zipfile.ZIP_STORED) as archive:
        for name, data in records:
            info = zipfile.ZipInfo(f"{folder}/{name}", date_time=(1980, 1, 1, 0, 0, 0))
            # pad the local header's extra field so that the record's bytes start aligned
            header = 30 + len(info.filename.encode())
            pad = -(f.tell() + header + 4) % ALIGNMENT
            info.extra = struct.pack("<HH", 0x4246, pad) + b"\0" * pad  # "FB", as torch's writer
            archive.writestr(info, data)
