"""``python -m affnav_sb3.perception.train_encoder --dataset DIR --out FILE``.

Trains the generic frozen visual encoder: the RGB branch of every method, standing in for the
paper's ImageNet ResNet-18 (no weights can be downloaded here). It is the same multi-label
ResNet-18 as the manipulation classifier, trained to recognise which object types are in view
(from the instance segmentation), with no affordance or manipulation label, so that BASELINE
and Ours(RGB) learn nothing about affordances from it (paper §4.2-4.3). Reports val mAP.
"""

from __future__ import annotations

from affnav_sb3.perception.train_manipulation import run


def main(argv: list[str] | None = None) -> None:
    run(argv, "object_types")


if __name__ == "__main__":
    main()
