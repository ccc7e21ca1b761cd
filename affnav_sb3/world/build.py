"""Building a populated scene, in one place: the floorplan's bodies (:class:`Scene`), the
variant's small objects and randomised states (:mod:`~affnav_sb3.world.variants`), then the
effects of the sources that are on (:mod:`~affnav_sb3.world.interactions`).

:class:`~affnav_sb3.world.scene.Scene` is the container and knows neither of the other two, so
``world/`` has no import cycle: ``scene`` <- ``interactions`` <- ``variants`` <- ``build``.
"""

from __future__ import annotations

from affnav_sb3.world.interactions import apply_effects
from affnav_sb3.world.scene import Scene
from affnav_sb3.world.variants import populate


def build_scene(floorplan: str, variant: int | None = 0) -> Scene:
    """The ``(floorplan, variant)`` world, ready to render and act in.

    :param floorplan: a floorplan name such as ``"FloorPlan1"``.
    :param variant: the seed of the small objects' arrangement and states; ``None`` builds the
        bare floorplan.
    """
    scene = Scene(floorplan)
    if variant is not None:
        scene.variant = variant
        populate(scene, variant)
        scene.refresh_segmentation()
    apply_effects(scene)
    return scene
