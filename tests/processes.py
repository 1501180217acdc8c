"""The process table as /proc shows it: which processes a test's command started, and their command lines."""

from __future__ import annotations

import os


def state_and_parent(pid: int) -> tuple[str, int] | None:
    """(state, parent pid) of `pid` from /proc/<pid>/stat (state "Z": a zombie); None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()  # after the command name, which may hold spaces
    except OSError:
        return None
    return fields[0], int(fields[1])


def process_table() -> dict[int, tuple[str, int]]:
    """pid -> (state, parent pid) of every process now."""
    table = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (stat := state_and_parent(int(entry))) is not None:
            table[int(entry)] = stat
    return table


def alive(pid: int) -> bool:
    """`pid` exists and is not a zombie."""
    stat = state_and_parent(pid)
    return stat is not None and stat[0] != "Z"


def children(pid: int) -> list[int]:
    """The pids whose parent is `pid`."""
    return [p for p, (_, parent) in process_table().items() if parent == pid]


def descendants(pid: int) -> list[int]:
    """Every live process under `pid` (children, their children, ...)."""
    parent_of = {p: parent for p, (state, parent) in process_table().items() if state != "Z"}
    found, frontier = [], [pid]
    while frontier:
        below = [p for p, parent in parent_of.items() if parent in frontier]
        found += below
        frontier = below
    return found


def command_of(pid: int) -> str:
    """Its command line, words joined by spaces ("" once it is gone)."""
    try:
        with open(f"/proc/{pid}/cmdline") as f:
            return f.read().replace("\0", " ")
    except OSError:
        return ""
