"""Tests of dacsac_lite.shapes: the one shape checker (names bind sizes, numbers are sizes, `*` any leading dims)."""

import pytest
import torch

from dacsac_lite.shapes import check_shape, format_shape, parse_shape


def test_names_bind_sizes_and_are_returned():
    assert check_shape(torch.zeros(2, 3, 4, 5), "B,3,H,W") == {"B": 2, "H": 4, "W": 5}
    assert check_shape(torch.zeros(2, 3, 4, 5), ["B", 3, "H", "W"]) == {"B": 2, "H": 4, "W": 5}
    assert check_shape(torch.zeros(4, 4), "N,N") == {"N": 4}
    assert check_shape(torch.zeros(3), "3") == {}
    assert check_shape(torch.tensor(1.0), "") == {}  # a scalar: no dims


def test_dims_of_an_earlier_check_must_match_and_are_kept():
    dims = check_shape(torch.zeros(2, 3, 4, 5), "B,C,H,W", "image")
    assert check_shape(torch.zeros(2, 4, 4), "B,4,4", "T", dims) == {"B": 2, "C": 3, "H": 4, "W": 5}
    assert dims == {"B": 2, "C": 3, "H": 4, "W": 5}  # not changed by the second call
    with pytest.raises(ValueError, match=r"^T must have shape \[B=2,4,4\], got \[3, 4, 4\]$"):
        check_shape(torch.zeros(3, 4, 4), "B,4,4", "T", dims)


def test_literal_mismatch():
    with pytest.raises(ValueError, match=r"^image must have shape \[B,3,H,W\], got \[2, 1, 4, 5\]$"):
        check_shape(torch.zeros(2, 1, 4, 5), "B,3,H,W", "image")


def test_a_recurring_name_must_have_one_size():
    with pytest.raises(ValueError, match=r"^x must have shape \[N,N\], got \[3, 4\]$"):
        check_shape(torch.zeros(3, 4), "N,N")


@pytest.mark.parametrize("shape", [(2, 3, 4), (2, 3, 4, 5, 1), ()])
def test_wrong_rank(shape):
    with pytest.raises(ValueError, match=rf"^depth must have shape \[B,1,H,W\], got \[{', '.join(map(str, shape))}\]$"):
        check_shape(torch.zeros(shape), "B,1,H,W", "depth")


def test_leading_star_takes_any_number_of_dims():
    for shape in [(4, 4), (7, 4, 4), (2, 7, 4, 4)]:
        assert check_shape(torch.zeros(shape), "*,4,4") == {}
    assert check_shape(torch.zeros(5, 2, 3), "*,H,3") == {"H": 2}
    with pytest.raises(ValueError, match=r"^x must have shape \[\*,4,4\], got \[4\]$"):
        check_shape(torch.zeros(4), "*,4,4")


@pytest.mark.parametrize("value", [None, [[1.0, 0.0]], 3.0])
def test_a_non_tensor_is_a_type_error(value):
    with pytest.raises(TypeError, match=rf"^K must be a torch.Tensor, got {type(value).__name__}$"):
        check_shape(value, "B,3,3", "K")


def test_spellings_of_a_shape_and_bad_shapes():
    assert parse_shape("[B, 3, H, W]") == parse_shape("B 3 H W") == parse_shape(("B", "3", "H", "W"))
    assert parse_shape("*,4,4") == (True, (4, 4))
    for bad in ["B,-1", "B,*", "3.5", "S-1", ("B", True)]:
        with pytest.raises(ValueError, match="is no size, name or leading"):
            parse_shape(bad)


def test_the_message_shows_sizes_of_dims():
    assert format_shape(False, ("B", 1, "H", "W"), {"B": 2, "W": 5}) == "[B=2,1,H,W=5]"
    assert format_shape(True, (3,), {}) == "[*,3]"
