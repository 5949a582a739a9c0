import pytest

torch = pytest.importorskip("torch")

from frameskip.testing import assert_same_item  # noqa: E402


def item(**changes):
    base = {"a": torch.arange(3, dtype=torch.float32), "task": "pick", "i": torch.tensor(4)}
    base.update(changes)
    return base


def test_equal_items_pass():
    assert_same_item(item(), item())


@pytest.mark.parametrize(
    "other, message",
    [
        (item(a=torch.arange(3, dtype=torch.float64)), "a: dtype"),
        (item(a=torch.arange(4, dtype=torch.float32)), "a: shape"),
        (item(a=torch.tensor([0.0, 1.0, 5.0])), "a: values differ"),
        (item(task="place"), "task: 'place' != 'pick'"),
        (item(i=4), "i: int != Tensor"),
        ({"task": "pick", "a": torch.arange(3, dtype=torch.float32), "i": torch.tensor(4)}, "keys"),
    ],
)
def test_each_difference_is_named(other, message):
    with pytest.raises(AssertionError, match=message):
        assert_same_item(other, item())
