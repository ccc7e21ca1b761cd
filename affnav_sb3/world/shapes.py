"""Primitive compositions that give each object type its look.

A shape is a list of :class:`Part` in the type's own frame: the origin is the centre of the
footprint's bottom, the front looks along +y, width is x and height is z. The catalogue picks a
shape by name and its two colours; sizes scale every part, so one template serves many types.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Part:
    geom: str  # "box", "cylinder" or "sphere"
    dims: tuple[float, ...]  # box: half extents; cylinder: (radius, height); sphere: (radius,)
    offset: tuple[float, float, float]  # centre of the part
    accent: bool = False  # drawn in the type's accent colour
    role: str = ""  # "door" or "indicator": the part whose colour shows open / on


def _box(w, d, h, x=0.0, y=0.0, z0=0.0, accent=False, role=""):
    return Part("box", (w / 2, d / 2, h / 2), (x, y, z0 + h / 2), accent, role)


def _cyl(r, h, x=0.0, y=0.0, z0=0.0, accent=False, role=""):
    return Part("cylinder", (r, h), (x, y, z0 + h / 2), accent, role)


def parts(shape: str, size: tuple[float, float, float]) -> list[Part]:
    """The parts of ``shape`` scaled to ``size`` (width, depth, height)."""
    w, d, h = size
    r = min(w, d) / 2
    t = 0.03  # panel thickness
    if shape == "box":
        return [_box(w, d, h)]
    if shape == "box2":  # a box with a contrasting band
        return [_box(w, d, h * 0.8), _box(w * 0.98, d * 0.98, h * 0.2, z0=h * 0.8, accent=True)]
    if shape == "sphere":
        return [Part("sphere", (r,), (0, 0, r))]
    if shape == "ellipsoid":
        return [
            Part("sphere", (h / 2,), (-w / 4, 0, h / 2)),
            Part("sphere", (h / 2,), (w / 4, 0, h / 2)),
        ]
    if shape == "wedge":
        return [_box(w, d, h), _box(w * 0.9, d * 0.3, h * 0.9, y=d * 0.4, accent=True)]
    if shape == "loaf":
        return [_box(w, d, h * 0.75), _box(w * 0.9, d * 0.8, h * 0.25, z0=h * 0.75, accent=True)]
    if shape == "disc":
        return [_cyl(r, h * 0.6), _cyl(r * 0.6, h * 0.4, z0=h * 0.6, accent=True)]
    if shape == "cylinder":
        return [_cyl(r, h), _cyl(r * 0.35, h * 0.02, z0=h, accent=True)]
    if shape == "bowl":
        return [
            _cyl(r * 0.6, h * 0.3),
            _cyl(r, h * 0.7, z0=h * 0.3),
            _cyl(r * 0.8, 0.005, z0=h, accent=True),
        ]
    if shape == "mug":
        return [_cyl(r, h), _box(w * 0.2, d * 0.2, h * 0.6, x=r + w * 0.1, z0=h * 0.2, accent=True)]
    if shape == "bottle":
        return [_cyl(r, h * 0.65), _cyl(r * 0.4, h * 0.35, z0=h * 0.65, accent=True)]
    if shape == "utensil":
        return [
            _box(w * 0.55, d, h, x=w * 0.225),
            _box(w * 0.45, d * 0.8, h, x=-w * 0.275, accent=True),
        ]
    if shape == "plunger":
        return [_cyl(r, h * 0.2, accent=True), _cyl(r * 0.25, h * 0.8, z0=h * 0.2)]
    if shape == "statue":
        return [
            _box(w, d, h * 0.15, accent=True),
            _cyl(r * 0.6, h * 0.55, z0=h * 0.15),
            Part("sphere", (r * 0.55,), (0, 0, h * 0.85)),
        ]
    if shape == "laptop":
        return [_box(w, d, 0.02), _box(w, 0.015, h - 0.02, y=-d / 2 + 0.01, z0=0.02, accent=True)]
    if shape == "racket":
        return [
            _box(w * 0.4, d * 0.15, h, x=-w * 0.3),
            _cyl(d / 2, h, x=w * 0.3 - d / 2 + w * 0.2, accent=True),
        ]
    if shape == "pan":
        return [
            _cyl(r, h),
            _cyl(r * 0.85, 0.005, z0=h, accent=False),
            _box(w * 0.6, d * 0.12, h * 0.5, x=r + w * 0.3, z0=h * 0.5, accent=True),
        ]
    if shape == "pot":
        return [_cyl(r, h), _box(w * 1.2, d * 0.1, h * 0.12, z0=h * 0.8, accent=True)]
    if shape == "table":
        leg = 0.05
        parts_ = [_box(w, d, 0.05, z0=h - 0.05)]
        for sx in (-1, 1):
            for sy in (-1, 1):
                parts_.append(
                    _box(
                        leg, leg, h - 0.05, x=sx * (w / 2 - leg), y=sy * (d / 2 - leg), accent=True
                    )
                )
        return parts_
    if shape == "dresser":
        return [
            _box(w, d, h),
            _box(w * 0.9, t, h * 0.25, y=d / 2, z0=h * 0.6, accent=True),
            _box(w * 0.9, t, h * 0.25, y=d / 2, z0=h * 0.25, accent=True),
        ]
    if shape == "shelf":
        return [
            _box(t, d, h, x=-w / 2 + t / 2),
            _box(t, d, h, x=w / 2 - t / 2),
            _box(w, d, t, z0=h * 0.3, accent=True),
            _box(w, d, t, z0=h * 0.65, accent=True),
            _box(w, d, t, z0=h - t, accent=True),
            _box(w, t, h, y=-d / 2 + t / 2),
        ]
    if shape == "bed":
        return [
            _box(w, d, h * 0.55, accent=True),
            _box(w * 0.96, d * 0.9, h * 0.45, y=d * 0.04, z0=h * 0.55),
            _box(w, 0.08, h * 1.8, y=-d / 2 + 0.04, accent=True),
            _box(w * 0.35, 0.3, 0.1, x=-w * 0.22, y=-d / 2 + 0.3, z0=h),
        ]
    if shape == "sofa":
        arm = min(0.18, w * 0.15)
        return [
            _box(w, d, h * 0.5),
            _box(w, d * 0.25, h, y=-d / 2 + d * 0.125, accent=True),
            _box(arm, d, h * 0.7, x=-w / 2 + arm / 2, accent=True),
            _box(arm, d, h * 0.7, x=w / 2 - arm / 2, accent=True),
        ]
    if shape == "tvstand":
        return [_box(w, d, h), _box(w * 0.8, 0.05, 0.55, y=-d * 0.2, z0=h, accent=True)]
    if shape in ("container", "safe"):
        out = [
            _box(w, d * 0.95, h, y=-d * 0.025),
            _box(w * 0.9, t, h * 0.85, y=d / 2 - t / 2, z0=h * 0.07, accent=True, role="door"),
        ]
        if shape == "safe":
            out.append(_cyl(0.04, 0.02, x=w * 0.25, y=d / 2 + 0.01, z0=h * 0.5))
        return out
    if shape == "drawer":
        return [
            _box(w, d * 0.95, h, y=-d * 0.025),
            _box(w * 0.9, t, h * 0.25, y=d / 2 - t / 2, z0=h * 0.7, accent=True, role="door"),
            _box(w * 0.9, t, h * 0.25, y=d / 2 - t / 2, z0=h * 0.4, accent=True),
            _box(w * 0.9, t, h * 0.25, y=d / 2 - t / 2, z0=h * 0.1, accent=True),
        ]
    if shape == "fridge":
        return [
            _box(w, d * 0.95, h, y=-d * 0.025),
            _box(w * 0.95, t, h * 0.6, y=d / 2 - t / 2, z0=h * 0.02, role="door", accent=True),
            _box(w * 0.95, t, h * 0.33, y=d / 2 - t / 2, z0=h * 0.65, accent=True),
        ]
    if shape == "microwave":
        return [
            _box(w, d * 0.95, h, y=-d * 0.025),
            _box(
                w * 0.65,
                t,
                h * 0.8,
                x=-w * 0.15,
                y=d / 2 - t / 2,
                z0=h * 0.1,
                role="door",
                accent=True,
            ),
            _box(w * 0.2, t, h * 0.6, x=w * 0.35, y=d / 2 - t / 2, z0=h * 0.2, role="indicator"),
        ]
    if shape == "toaster":
        return [
            _box(w, d, h * 0.9),
            _box(w * 0.7, d * 0.15, h * 0.1, y=-d * 0.2, z0=h * 0.9, accent=True),
            _box(w * 0.7, d * 0.15, h * 0.1, y=d * 0.2, z0=h * 0.9, accent=True),
            _box(w * 0.15, t, h * 0.2, x=w * 0.3, y=d / 2, z0=h * 0.3, role="indicator"),
        ]
    if shape == "coffee":
        return [
            _box(w, d * 0.5, h, y=-d * 0.25),
            _box(w, d, h * 0.2, z0=h * 0.8, accent=True),
            _box(w, d, h * 0.1, accent=True),
            _box(w * 0.2, t, h * 0.15, x=w * 0.3, y=d * 0.0, z0=h * 0.55, role="indicator"),
        ]
    if shape == "burner":
        return [_cyl(r, h, role="indicator"), _cyl(r * 0.55, h * 0.3, z0=h, accent=True)]
    if shape == "basin":
        return [
            _box(w, d, h * 0.3),
            _box(w, t, h * 0.7, y=d / 2 - t / 2, z0=h * 0.3),
            _box(w, t, h * 0.7, y=-d / 2 + t / 2, z0=h * 0.3),
            _box(t, d, h * 0.7, x=w / 2 - t / 2, z0=h * 0.3),
            _box(t, d, h * 0.7, x=-w / 2 + t / 2, z0=h * 0.3),
            _box(w * 0.9, d * 0.85, 0.005, z0=h * 0.3, accent=True),
        ]
    if shape == "faucet":
        return [
            _cyl(w / 2, h * 0.8),
            _box(w * 0.6, d, w * 0.6, y=d / 2, z0=h * 0.8 - w * 0.3),
            _cyl(w * 0.25, h * 0.15, y=d * 0.9, z0=h * 0.55, accent=True, role="indicator"),
        ]
    if shape == "toilet":
        return [
            _box(w * 0.8, d * 0.3, h, y=-d / 2 + d * 0.15, accent=True),
            _cyl(w / 2, h * 0.55, y=d * 0.1),
            _cyl(w * 0.35, 0.01, y=d * 0.1, z0=h * 0.55, accent=True),
        ]
    if shape == "holder":
        return [
            _box(w, d * 0.3, h, y=-d * 0.35, accent=True),
            _box(w, d * 0.3, h * 0.4, y=d * 0.2, z0=h * 0.3),
        ]
    raise ValueError(f"Unknown shape {shape!r}")
