import pytest

from frameskip.extras import require


def test_require_imports_an_installed_module():
    assert require("json", "data", "anything").dumps([1]) == "[1]"


def test_a_missing_module_names_the_extra_and_the_purpose():
    expected = r"reading X needs nopkg: pip install 'frameskip\[rlds\]'"
    with pytest.raises(ImportError, match=expected):
        require("nopkg.sub", "rlds", "reading X")
