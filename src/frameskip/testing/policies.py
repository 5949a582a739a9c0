"""lerobot-train flags of the smallest LeRobot policy the tests train on the CPU offline.

``SMALL_ACT_FLAGS``: ACT with an untrained ResNet-18 (no download), a 32-wide one-layer
transformer and chunks of 8 actions (about 11 M parameters, the backbone's; a step at batch
4 takes a fraction of a second on one core).
"""

SMALL_ACT_FLAGS = (
    "--policy.type=act",
    "--policy.device=cpu",
    "--policy.push_to_hub=false",
    "--policy.pretrained_backbone_weights=null",
    "--policy.chunk_size=8",
    "--policy.n_action_steps=8",
    "--policy.dim_model=32",
    "--policy.n_heads=2",
    "--policy.dim_feedforward=64",
    "--policy.n_encoder_layers=1",
    "--policy.n_decoder_layers=1",
    "--policy.n_vae_encoder_layers=1",
    "--policy.latent_dim=4",
)
