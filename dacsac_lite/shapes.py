"""One shape checker for tensor arguments, in the style of kornia's `KORNIA_CHECK_SHAPE(x, ["B", "3", "H", "W"])`.

A shape is written as its dims, `"B,3,H,W"` (or a sequence, `["B", 3, "H", "W"]`):

- a number is the size the dim must have;
- a name (a Python identifier: `B`, `H`, `h`, `KH`) is any size, the same wherever the name recurs;
- a leading `*` stands for any number of leading dims (none included).

`check_shape` returns the sizes it bound to the names; given such a dict (`dims=`) it checks that a second
tensor has the same sizes there, e.g. the batch and image size of the first:

    dims = check_shape(image, "B,3,H,W", "image")
    check_shape(depth, "B,1,H,W", "depth", dims)

Shapes only: the checks of values (NaN, inf, signs) are `dacsac_lite.valuecheck`'s. This module imports
nothing from the package (every module may use it).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence

import torch

Dims = dict[str, int]  # sizes bound to the names of a shape, e.g. {"B": 2, "H": 40, "W": 64}
Spec = tuple[bool, tuple[int | str, ...]]  # (leading `*`?, the other dims: sizes and names)


@functools.lru_cache(maxsize=512)
def parse_shape(shape: str | tuple[str | int, ...]) -> Spec:
    """`"*,B,3"` (brackets, commas and spaces all separate) or a tuple of names and sizes -> (leading `*`, dims).

    >>> parse_shape("[B,3,H,W]")
    (False, ('B', 3, 'H', 'W'))
    >>> parse_shape(("*", 4, 4))
    (True, (4, 4))
    """
    tokens = shape.replace("[", " ").replace("]", " ").replace(",", " ").split() if isinstance(shape, str) else shape
    star = len(tokens) > 0 and tokens[0] == "*"
    dims: list[int | str] = []
    for token in tokens[int(star) :]:
        if isinstance(token, int) and not isinstance(token, bool) and token >= 0:
            dims.append(token)
        elif isinstance(token, str) and token.isdecimal():
            dims.append(int(token))
        elif isinstance(token, str) and token.isidentifier():
            dims.append(token)
        else:
            raise ValueError(f"shape {shape!r}: {token!r} is no size, name or leading '*'")
    return star, tuple(dims)


def format_shape(star: bool, dims: tuple[int | str, ...], bound: Mapping[str, int]) -> str:
    """The shape as the messages write it, a name with a size in `bound` as `name=size` -> e.g. "[B=2,1,H,W]".

    >>> format_shape(True, ("B", 3, "H"), {"B": 2})
    '[*,B=2,3,H]'
    """
    parts = ["*"] * int(star) + [f"{d}={bound[d]}" if isinstance(d, str) and d in bound else str(d) for d in dims]
    return "[" + ",".join(parts) + "]"


def check_shape(
    x: torch.Tensor, shape: str | Sequence[str | int], name: str = "x", dims: Mapping[str, int] | None = None
) -> Dims:
    """Raise unless `x` is a tensor of `shape` (see the module); return `dims` joined with the sizes of its names.

    TypeError when `x` is no tensor; ValueError "`name` must have shape [...], got [...]" when the rank or a
    size differs, or a name's size differs from the same name elsewhere in `x` or in `dims` (the expected
    shape then shows the size from `dims`, `H=4`).

    >>> image = torch.zeros(2, 3, 4, 5)
    >>> dims = check_shape(image, "B,3,H,W", "image")
    >>> dims
    {'B': 2, 'H': 4, 'W': 5}
    >>> check_shape(torch.zeros(2, 1, 4, 5), "B,1,H,W", "depth", dims)  # same B, H, W as the image
    {'B': 2, 'H': 4, 'W': 5}
    >>> check_shape(torch.zeros(2, 1, 4, 6), "B,1,H,W", "depth", dims)
    Traceback (most recent call last):
    ...
    ValueError: depth must have shape [B=2,1,H=4,W=5], got [2, 1, 4, 6]
    >>> check_shape(torch.zeros(3, 4), "N,N", "A")  # a name recurs: the same size
    Traceback (most recent call last):
    ...
    ValueError: A must have shape [N,N], got [3, 4]
    >>> check_shape(torch.zeros(5, 2, 4, 4), ["*", 4, 4], "T")  # any leading dims
    {}
    >>> check_shape([[1.0, 0.0], [0.0, 1.0]], "2,2", "K")
    Traceback (most recent call last):
    ...
    TypeError: K must be a torch.Tensor, got list
    """
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    star, want = parse_shape(shape if isinstance(shape, str) else tuple(shape))
    got = tuple(x.shape)
    given = dims if dims is not None else {}
    bound = dict(given)
    ok = len(got) >= len(want) if star else len(got) == len(want)
    if ok:
        for size, dim in zip(got[len(got) - len(want) :], want):
            ok = size == dim if isinstance(dim, int) else bound.setdefault(dim, size) == size
            if not ok:
                break
    if not ok:
        raise ValueError(f"{name} must have shape {format_shape(star, want, given)}, got {list(got)}")
    return bound
