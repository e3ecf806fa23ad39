"""COLOSSEUM's 20-colour library (the RLBench colour list), RGB in [0, 1]. It includes black and white."""

from __future__ import annotations

COLORS: dict[str, tuple[float, float, float]] = {
    "red": (1.0, 0.0, 0.0),
    "maroon": (0.5, 0.0, 0.0),
    "lime": (0.0, 1.0, 0.0),
    "green": (0.0, 0.5, 0.0),
    "blue": (0.0, 0.0, 1.0),
    "navy": (0.0, 0.0, 0.5),
    "yellow": (1.0, 1.0, 0.0),
    "cyan": (0.0, 1.0, 1.0),
    "magenta": (1.0, 0.0, 1.0),
    "silver": (0.75, 0.75, 0.75),
    "gray": (0.5, 0.5, 0.5),
    "orange": (1.0, 0.5, 0.0),
    "olive": (0.5, 0.5, 0.0),
    "purple": (0.5, 0.0, 0.5),
    "teal": (0.0, 0.5, 0.5),
    "azure": (0.0, 0.5, 1.0),
    "violet": (0.5, 0.0, 1.0),
    "rose": (1.0, 0.0, 0.5),
    "black": (0.0, 0.0, 0.0),
    "white": (1.0, 1.0, 1.0),
}
COLOR_NAMES: list[str] = list(COLORS)
# Colours too close to the default table or to each other to be told apart reliably are still allowed: the
# low-contrast cases (black, navy, maroon on a dark render background) are what the colour inversion targets.
DARK_COLORS = ("black", "navy", "maroon", "gray", "green", "purple", "teal", "olive")
DARK_TASKS = ("stack_cups", "setup_chess")   # the dark-object tasks (Table III: colour inversion)


_BY_RGB = {tuple(round(v, 4) for v in rgb): name for name, rgb in COLORS.items()}


def palette_name(color) -> str | None:
    """The palette name of an RGB(A) colour, None for a colour outside the palette (or no colour)."""
    if color is None:
        return None
    return _BY_RGB.get(tuple(round(float(v), 4) for v in tuple(color)[:3]))


def rgba(name_or_rgb, alpha: float = 1.0) -> list[float]:
    rgb = COLORS[name_or_rgb] if isinstance(name_or_rgb, str) else tuple(name_or_rgb)
    return [float(rgb[0]), float(rgb[1]), float(rgb[2]), float(alpha)]
