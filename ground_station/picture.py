"""A small top-down picture of the vehicle and the path, in ASCII, from one status.

Drawn in the path's frame at P: the path runs left to right along its tangent (`>` marks the
direction of travel), so its right-hand (starboard) side is below; the vehicle `@` sits d from the
path, its nose line (`-`, `|`, `/`, `\\`) points along its course, and the dotted line runs to the
LOS point S, which lies LOS_M ahead of P: when the nose line lies on the dots the vehicle is on the
desired course. A terminal cell is about twice as tall as wide, so a row spans twice the metres of
a column and angles look true. The scale bar says how many metres a stretch is.
"""

from __future__ import annotations

import math

from ground_station.status import Status, wrap_angle

WIDTH, HEIGHT = 46, 15
"""Picture size in cells inside its frame (the scale bar and legend come below)."""
VEHICLE_COL = 8
"""The vehicle's column: room behind it for its nose when it points back."""
NICE_M = (0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500)


def _nose_char(relative: float) -> str:
    """The line character along a direction `relative` to the path (clockwise = down the screen)."""
    angle = math.degrees(relative) % 180.0
    if angle < 22.5 or angle >= 157.5:
        return "-"
    if angle < 67.5:
        return "\\"
    if angle < 112.5:
        return "|"
    return "/"


def _scale_bar(m_per_col: float) -> str:
    metres = min(NICE_M, key=lambda m: abs(m / m_per_col - 10))
    cols = max(2, round(metres / m_per_col))
    return "|" + "-" * (cols - 2) + f"|  {metres:g} m"


def picture(status: Status | None) -> list[str]:
    """HEIGHT + 4 lines of at most WIDTH + 2 characters: the framed grid, the scale bar, the legend."""
    needed = (status.d, status.course, status.path_course, status.lookahead_m) if status else (None,)
    if any(v is None for v in needed):
        return ["(top-down picture: waiting for the learner's path geometry)"] + [""] * (HEIGHT + 3)
    d, lookahead = status.d, max(status.lookahead_m, 1.0)
    relative = wrap_angle(status.course - status.path_course)  # > 0: turned to starboard of the tangent
    # metres per column: S and the vehicle both fit, with the path row and a margin
    along_cols = WIDTH - VEHICLE_COL - 3
    lateral_rows = HEIGHT - 3
    m_per_col = max(lookahead / along_cols, (abs(d) + 2.0) / (2 * lateral_rows), 0.1)
    m_per_row = 2 * m_per_col
    middle = d / 2  # lateral position at the picture's middle row: path and vehicle both in view
    def cell(along_m: float, lateral_m: float) -> tuple[int, int]:
        return (VEHICLE_COL + round(along_m / m_per_col), HEIGHT // 2 + round((lateral_m - middle) / m_per_row))

    grid = [[" "] * WIDTH for _ in range(HEIGHT)]

    def put(col: int, row: int, char: str, over: bool = True) -> None:
        if 0 <= col < WIDTH and 0 <= row < HEIGHT and (over or grid[row][col] == " "):
            grid[row][col] = char

    _, path_row = cell(0.0, 0.0)
    for col in range(WIDTH):
        put(col, path_row, ">" if col % 8 == 7 else "-")
    vehicle = cell(0.0, d)
    target = cell(lookahead, 0.0)
    steps = max(abs(target[0] - vehicle[0]), abs(target[1] - vehicle[1]), 1)
    for k in range(1, steps):  # the line of sight to S: the desired course
        put(round(vehicle[0] + (target[0] - vehicle[0]) * k / steps),
            round(vehicle[1] + (target[1] - vehicle[1]) * k / steps), ".")
    dx, dy = math.cos(relative), math.sin(relative) / 2  # a row is two columns tall
    nose = _nose_char(relative)
    scale = 1.0 / max(abs(dx), abs(dy))
    for k in range(1, 5):
        put(vehicle[0] + round(k * dx * scale), vehicle[1] + round(k * dy * scale), nose)
    if vehicle[1] != path_row:
        put(vehicle[0], path_row, "P")
    put(*target, "S")
    put(*vehicle, "@")
    border = "+" + "-" * WIDTH + "+"
    return [border, *("|" + "".join(row) + "|" for row in grid), border, _scale_bar(m_per_col), LEGEND]


TITLE = "from above: path left to right, starboard below"
LEGEND = "@ vehicle + nose   .. line of sight to S"
