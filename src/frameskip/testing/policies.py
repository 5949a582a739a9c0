"""lerobot-train flags of the smallest LeRobot policy the tests train on the CPU offline.

``SMALL_ACT_FLAGS``: ACT with an untrained ResNet-18 (no download), a 32-wide one-layer
transformer and chunks of 8 actions (about 11 M parameters, the backbone's; a step at batch
4 takes a fraction of a second on one core).
"""

from frameskip.testing.datasets import SMALL_ACT

SMALL_ACT_FLAGS = (
    "--policy.type=act",
    "--policy.device=cpu",
    "--policy.push_to_hub=false",
    "--policy.pretrained_backbone_weights=null",
    *SMALL_ACT,
)
