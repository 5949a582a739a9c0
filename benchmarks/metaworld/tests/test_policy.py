"""The flow-matching policy: shapes, determinism given noise, and that it learns."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from frameskip_metaworld.policy import FlowPolicy  # noqa: E402


def test_sample_shapes_clip_and_determinism():
    torch.manual_seed(0)
    pol = FlowPolicy(5, 2, 3, chunk=4, hidden=32, layers=2)
    state, task = torch.randn(6, 5), torch.tensor([0, 1, 2, 0, 1, 2])
    noise = torch.randn(6, 4, 2, generator=torch.Generator().manual_seed(3))
    a = pol.sample(state, task, noise, steps=3)
    assert a.shape == (6, 4, 2) and a.abs().max() <= 1.0
    torch.testing.assert_close(a, pol.sample(state, task, noise, steps=3))


def test_flow_matching_fits_a_state_dependent_chunk():
    torch.set_num_threads(1)
    torch.manual_seed(0)
    n = 256
    state = torch.rand(n, 3) * 2 - 1
    task = torch.randint(0, 2, (n,))
    target = torch.stack([state[:, :2] * 0.8 * (1 - 2 * task[:, None])] * 4, dim=1)  # (n, 4, 2)
    pol = FlowPolicy(
        3,
        2,
        2,
        chunk=4,
        hidden=64,
        layers=2,
        action_stats=(np.zeros(2), np.full(2, 0.5)),
    )
    opt = torch.optim.Adam(pol.parameters(), 3e-3)
    gen = torch.Generator().manual_seed(0)
    pad = torch.zeros(n, 4, dtype=torch.bool)
    first = pol.loss(state, task, target, pad, gen).item()
    for _ in range(400):
        loss = pol.loss(state, task, target, pad, gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.5 * first
    noise = torch.randn(n, 4, 2, generator=gen)
    pred = pol.sample(state, task, noise, steps=10)
    assert (pred - target).abs().mean() < 0.15
    # padded steps do not count
    pad[:, 2:] = True
    assert pol.loss(state, task, target, pad, gen).item() >= 0


def test_image_policy_sees_the_image():
    torch.manual_seed(0)
    pol = FlowPolicy(5, 2, 2, chunk=4, hidden=32, layers=1, image_size=32)
    assert pol.uses_images
    state, task = torch.randn(3, 5), torch.tensor([0, 1, 0])
    image = torch.randint(0, 256, (3, 32, 32, 3), dtype=torch.uint8)
    noise = torch.randn(3, 4, 2, generator=torch.Generator().manual_seed(0))
    a = pol.sample(state, task, noise, steps=2, image=image)
    b = pol.sample(state, task, noise, steps=2, image=255 - image)
    assert a.shape == (3, 4, 2) and not torch.equal(a, b)
    loss = pol.loss(state, task, torch.zeros(3, 4, 2), image=image)
    loss.backward()
    assert pol.image_encoder[0].weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="image-conditioned"):
        pol.sample(state, task, noise)
    assert not FlowPolicy(5, 2, 2).uses_images
