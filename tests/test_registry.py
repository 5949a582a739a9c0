import pytest

from frameskip.registry import Registry


def test_register_look_up_and_list_in_order():
    reg: Registry[int] = Registry("widget")
    reg.register("b")(2)
    reg.register("a")(1)
    assert reg.names() == ("b", "a") and list(reg) == ["b", "a"]
    assert reg["a"] == 1 and "a" in reg and "c" not in reg and 3 not in reg
    assert reg.check("b") == "b"
    assert "widget" in repr(reg)


def test_unknown_names_list_the_valid_ones_and_the_extra_names():
    reg: Registry[int] = Registry("widget", also=("off",))
    reg.register("one")(1)
    with pytest.raises(ValueError, match="unknown widget 'two'; valid: one, off"):
        reg["two"]
    with pytest.raises(ValueError, match="unknown widget 3"):
        reg.check(3)


def test_a_name_is_registered_once():
    reg: Registry[int] = Registry("widget")
    reg.register("one")(1)
    with pytest.raises(ValueError, match="widget 'one' is registered twice"):
        reg.register("one")(2)


def test_decorator_returns_the_object():
    reg: Registry = Registry("fn")

    @reg.register("f")
    def f():
        return 7

    assert f() == 7 and reg["f"] is f
