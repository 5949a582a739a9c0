"""A small action-chunk policy with a flow-matching action head (an action expert in miniature).

Given the state s (S,) and the task id, the policy predicts a chunk of H actions (H, D).
An observation encoder maps ``[normalised s, task embedding]`` to a context c (W,); a
velocity field ``v(c, x_tau, tau)`` (an MLP over the flattened chunk, the context and
sinusoidal features of the flow time tau) is trained by conditional flow matching on the
straight path from noise to data:

    x_tau = (1 - tau) * x_0 + tau * x_1,   x_0 ~ N(0, I),  x_1 = normalised chunk,
    loss  = || v(c, x_tau, tau) - (x_1 - x_0) ||^2   (mean over unpadded steps and dims),

with tau ~ U(0, 1). Inference integrates dx/dtau = v from the given noise x_0 with
``flow_steps`` Euler steps and de-normalises; actions are clipped to [-1, 1].

With ``image_size > 0`` the policy is image-conditioned: a small CNN (three stride-2
convolutions, 16/32/32 channels, then a linear layer to 128 features) encodes the
(B, H, W, 3) uint8 camera image, and its features join the state and task embedding at the
observation encoder's input.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn


class FlowPolicy(nn.Module):
    """Flow-matching action-chunk policy conditioned on state and task.

    Args:
        state_dim: S.  action_dim: D.  n_tasks: number of task ids.
        chunk: H.  hidden: W.  layers: hidden layers of the velocity field.
        task_dim: task-embedding width.  time_dim: flow-time feature width (even).
        state_stats, action_stats: ``(mean, std)`` arrays of shape (S,) / (D,) for
            normalisation (std floored at 1e-3).
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        n_tasks: int,
        *,
        chunk: int = 8,
        hidden: int = 256,
        layers: int = 3,
        task_dim: int = 32,
        time_dim: int = 32,
        state_stats: tuple[np.ndarray, np.ndarray] | None = None,
        action_stats: tuple[np.ndarray, np.ndarray] | None = None,
        image_size: int = 0,
    ) -> None:
        super().__init__()
        self.image_size = int(image_size)
        self.state_dim, self.action_dim, self.chunk = state_dim, action_dim, chunk
        self.time_dim = time_dim

        def stats(pair, dim):
            if pair is None:
                return torch.zeros(dim), torch.ones(dim)
            mean, std = (torch.as_tensor(np.asarray(x), dtype=torch.float32) for x in pair)
            return mean, std.clamp_min(1e-3)

        pairs = (("state", state_stats, state_dim), ("action", action_stats, action_dim))
        for name, pair, dim in pairs:
            mean, std = stats(pair, dim)
            self.register_buffer(f"{name}_mean", mean)
            self.register_buffer(f"{name}_std", std)
        self.task_embedding = nn.Embedding(n_tasks, task_dim)
        image_features = 0
        if self.image_size:
            image_features = 128
            side = self.image_size
            for _ in range(3):
                side = (side + 1) // 2
            self.image_encoder = nn.Sequential(
                nn.Conv2d(3, 16, 5, stride=2, padding=2),
                nn.GELU(),
                nn.Conv2d(16, 32, 3, stride=2, padding=1),
                nn.GELU(),
                nn.Conv2d(32, 32, 3, stride=2, padding=1),
                nn.GELU(),
                nn.Flatten(),
                nn.Linear(32 * side * side, image_features),
                nn.GELU(),
            )
        self.encoder = nn.Sequential(
            nn.Linear(state_dim + task_dim + image_features, hidden),
            nn.GELU(),
            nn.Linear(hidden, hidden),
            nn.GELU(),
        )
        width = hidden + chunk * action_dim + time_dim
        blocks: list[nn.Module] = []
        for _ in range(layers):
            blocks += [nn.Linear(width, hidden), nn.GELU()]
            width = hidden
        blocks.append(nn.Linear(hidden, chunk * action_dim))
        self.velocity_net = nn.Sequential(*blocks)
        half = time_dim // 2
        freqs = torch.exp(torch.linspace(0.0, math.log(1000.0), half))
        self.register_buffer("time_freqs", freqs)

    @property
    def uses_images(self) -> bool:
        return self.image_size > 0

    # -- pieces ------------------------------------------------------------------------------
    def context(
        self, state: torch.Tensor, task: torch.Tensor, image: torch.Tensor | None = None
    ) -> torch.Tensor:
        """(B, S) raw state, (B,) task ids, (B, H, W, 3) uint8 image (image policy) ->
        (B, W) context."""
        s = (state - self.state_mean) / self.state_std
        parts = [s, self.task_embedding(task)]
        if self.uses_images:
            if image is None:
                raise ValueError("this policy is image-conditioned: pass image=(B, H, W, 3)")
            pixels = image.permute(0, 3, 1, 2).to(torch.float32) / 255.0 - 0.5
            parts.append(self.image_encoder(pixels))
        return self.encoder(torch.cat(parts, dim=-1))

    def velocity(self, ctx: torch.Tensor, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """(B, W) context, (B, H, D) point on the path, (B,) flow time -> (B, H, D)."""
        angles = tau[:, None] * self.time_freqs[None, :]
        feats = torch.cat([torch.sin(angles), torch.cos(angles)], dim=-1)
        out = self.velocity_net(torch.cat([ctx, x.flatten(1), feats], dim=-1))
        return out.view(-1, self.chunk, self.action_dim)

    def normalise_actions(self, actions: torch.Tensor) -> torch.Tensor:
        return (actions - self.action_mean) / self.action_std

    # -- training ----------------------------------------------------------------------------
    def loss(
        self,
        state: torch.Tensor,
        task: torch.Tensor,
        actions: torch.Tensor,
        pad: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        image: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Flow-matching loss of a batch: (B, S), (B,), (B, H, D) actions, (B, H) pad mask,
        (B, H, W, 3) uint8 images for the image policy."""
        x1 = self.normalise_actions(actions)
        x0 = torch.randn(x1.shape, generator=generator)
        tau = torch.rand(x1.shape[0], generator=generator)
        xt = (1 - tau)[:, None, None] * x0 + tau[:, None, None] * x1
        ctx = self.context(state, task, image)
        err = (self.velocity(ctx, xt, tau) - (x1 - x0)).pow(2).mean(-1)
        if pad is None:
            return err.mean()
        keep = (~pad).to(err.dtype)
        return (err * keep).sum() / keep.sum().clamp_min(1.0)

    # -- inference ---------------------------------------------------------------------------
    @torch.no_grad()
    def sample(
        self,
        state: torch.Tensor,
        task: torch.Tensor,
        noise: torch.Tensor,
        steps: int = 10,
        image: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Action chunks (B, H, D) in [-1, 1] from (B, S) states, (B,) tasks and (B, H, D)
        initial noise, with ``steps`` Euler steps of the learned flow."""
        ctx = self.context(state, task, image)
        x = noise
        dt = 1.0 / steps
        for k in range(steps):
            tau = torch.full((x.shape[0],), k * dt)
            x = x + dt * self.velocity(ctx, x, tau)
        return (x * self.action_std + self.action_mean).clamp(-1.0, 1.0)
