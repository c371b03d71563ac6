"""The gather's tables built in C++ from each step's affine terms (maps.built_offsets, gather.cpp's
lftorch_gather_tables) are the numpy walk's (maps.table_offsets over IndexMap.tables) bit for bit: every kind of
step before and after a refocus of each mode, on integral images of column strides 1-3 and on sources of other
(hogel, direction) strides (hogel-major, and arbitrary), odd sizes, square and not, batches of 5, 1 and 0."""

import itertools

import numpy as np
import pytest
import torch

from lftorch import Frame
from lftorch.augment import functional as FN
from lftorch.augment import maps

pytestmark = pytest.mark.skipif(maps._library() is None, reason="the C++ gather kernel is not built here")

BEFORE = ("none", "subsample", "area", "turned", "views")
MODES = (None, "nearest", "bilinear", "bicubic")
AFTER = ("none", "turned", "area")


def _chain(batch, before, mode, after, square, seed=0):
    """A map of ``before`` (a scale by stride 1-3 with its method; that scale then mirrors, a transpose where the
    counts allow and quarter turns; or an angular stride), a refocus of ``mode`` (``None``: none) by shifts that
    include 0 and whole hogels, and ``after`` (turns, or a box scale by 2), composed as IndexMap.then composes
    them."""
    g = torch.Generator().manual_seed(seed)
    hogels, directions = ((15, 15), (5, 5)) if square else ((15, 13), (5, 3))
    index = maps.IndexMap.identity(batch, hogels, directions)
    size = (5, 5) if square else (5, 4)
    if before in ("subsample", "area", "turned"):
        k = torch.randint(1, 4, (batch,), generator=g)
        x0 = (torch.rand(batch, generator=g) * (hogels[0] - k * size[0] + 1)).long()
        y0 = (torch.rand(batch, generator=g) * (hogels[1] - k * size[1] + 1)).long()
        index = index.then(FN.window_step(batch, hogels, directions, size, x0, y0, k,
                                          "area" if before == "area" else "subsample"))
        hogels = size
        if before == "turned":
            swap = (torch.rand(batch, generator=g) > 0.5) & square
            index = index.then(FN.d4_step(batch, hogels, directions, swap, torch.rand(batch, 2, generator=g) > 0.5))
            if square:
                index = index.then(FN.rot90_step(batch, hogels, directions, torch.randint(0, 4, (batch,), generator=g)))
    elif before == "views":
        counts = tuple((a - 1) // 2 + 1 for a in directions)
        index = index.then(FN.views_step(batch, hogels, directions, counts, 0, 0, (2, 2)))
        directions = counts
    if mode is not None:
        shift = (torch.rand(batch, generator=g).double() * 4 - 2).numpy()
        shift[:2] = (0.0, 1.0)[:batch]
        index = index.then(maps.Shift(hogels, directions, shift, mode))
    if after == "turned":
        reverse = torch.rand(batch, 2, generator=g) > 0.5
        index = index.then(FN.rot90_step(batch, hogels, directions, torch.randint(0, 4, (batch,), generator=g))
                           if square else FN.d4_step(batch, hogels, directions, np.zeros(batch, bool), reverse))
    elif after == "area":
        half = (hogels[0] // 2, hogels[1] // 2)
        index = index.then(FN.window_step(batch, hogels, directions, half, 1, 0, 2, "area"))
    return index


def _integral(directions, col, row):
    """The (hogel, direction) strides per axis of an integral image of ``directions`` whose columns and rows lie
    ``col`` and ``row`` elements apart."""
    return (directions[0] * col, col), (directions[1] * row, row)


# an integral image of 6 × 6 hogels of 3 × 3 directions (the small maps below)
SMALL = _integral((3, 3), 1, 18)


def _same(built, walked):
    for name in ("offset", "weight", "label", "axis"):
        for mine, theirs in zip(getattr(built, name), getattr(walked, name)):
            assert mine.dtype == theirs.dtype and mine.shape == theirs.shape, name
            assert np.array_equal(mine, theirs), name
    assert (built.valid is None) == (walked.valid is None)
    if built.valid is not None:
        for mine, theirs in zip(built.valid, walked.valid):
            assert mine.shape == theirs.shape and np.array_equal(mine.astype(bool), theirs)
    assert built.weighted == walked.weighted


@pytest.mark.parametrize("before, mode, after", list(itertools.product(BEFORE, MODES, AFTER)))
def test_tables_built_from_the_affine_terms_are_the_walk_s_bit_for_bit(before, mode, after):
    hogel_major = {True: ((25, 1), (15 * 25, 5)), False: ((15, 1), (15 * 15, 5))}  # (C, Ny, Nx, Ay, Ax) memory
    for square, batch, strides in ((True, 5, _integral((5, 5), 1, 75)), (False, 5, _integral((5, 3), 3, 7 * 75)),
                                   (True, 1, _integral((5, 5), 2, 150)), (False, 0, _integral((5, 3), 1, 75)),
                                   (True, 5, hogel_major[True]), (False, 5, hogel_major[False]),
                                   (False, 5, ((7, 2), (1000, 3)))):
        index = _chain(batch, before, mode, after, square)
        built = maps.built_offsets(index, strides)
        assert built is not None
        _same(built, maps.table_offsets(index, strides))
        if batch > 1 and mode is not None:
            assert not built.valid[0].all() and built.valid[0].any()  # rays shifted in from outside


def test_the_built_tables_prune_taps_that_weigh_nothing_as_the_walk_does():
    """Shifts by whole hogels leave every line's second bilinear tap at weight 0: pruned, one tap of weight 1 (0 on
    the lines shifted in from outside)."""
    whole = maps.IndexMap.identity(3, (6, 6), (3, 3)).then(maps.Shift((6, 6), (3, 3), np.array([0.0, 1.0, -2.0]),
                                                                      "bilinear"))
    built = maps.built_offsets(whole, SMALL)
    assert built.offset[0].shape[-1] == 1 and set(np.unique(built.weight[0])) == {0.0, 1.0}
    _same(built, maps.table_offsets(whole, SMALL))


def test_the_builder_refuses_what_it_cannot_read_naming_it():
    index = maps.IndexMap.identity(2, (6, 6), (3, 3))
    with pytest.raises(ValueError, match="2 finite shifts"):
        maps.built_offsets(index.then(maps.Shift((6, 6), (3, 3), np.array([0.5, np.nan]), "bilinear")), SMALL)
    step = FN.d4_step(2, (6, 6), (3, 3), np.zeros(2, bool), np.ones((2, 2), bool))
    bad = maps.Step(step.hogels, step.directions, step.swap, step.p0, step.p1, step.q0, step.q1, step.taps[:1],
                    step.weights[:1], step.label)
    with pytest.raises(ValueError, match="taps and weights"):
        maps.built_offsets(index.then(bad), SMALL)
    with pytest.raises(ValueError, match="refocus's mode must be one of .* got 'Bilinear'"):  # (a KeyError before)
        maps.Shift((6, 6), (3, 3), np.array([0.5, 0.5]), "Bilinear")
    past = maps.Step(step.hogels, step.directions, step.swap, step.p0 + 1, step.p1, step.q0, step.q1, step.taps,
                     step.weights, step.label)  # hogel 6 of 6
    with pytest.raises(ValueError, match="reads outside the source"):
        maps.built_offsets(index.then(past), SMALL)
    for builder in (maps.built_offsets, maps.table_offsets):  # one stride per axis, as the tables took before
        with pytest.raises(ValueError, match=r"\(hogel, direction\) along x.*got \(1, 18\)"):
            builder(index, (1, 18))


def test_chains_the_builder_does_not_take_are_walked_in_numpy():
    """Two refocuses in one map: no built tables; gather then walks the chain (and equals refocusing twice)."""
    once = maps.IndexMap.identity(2, (6, 6), (3, 3)).then(maps.Shift((6, 6), (3, 3), np.array([0.5, -0.7]),
                                                                     "bilinear"))
    twice = once.then(once.steps[0])
    assert maps.built_offsets(twice, SMALL) is None and maps.built_offsets(once, SMALL) is not None
    source = torch.rand(2, 1, 18, 18, dtype=torch.float64)
    torch.testing.assert_close(maps.gather(source, twice), maps.gather(maps.gather(source, once), once),
                               atol=1e-12, rtol=0)


def test_a_run_of_mirrors_transposes_and_turns_composed_as_integers_gives_the_steps_tables():
    """The pipeline composes consecutive mirrors, transposes and quarter turns per sample as one element of the
    square's symmetry group (_Batch.turned); its one step has the tables of composing each op's own step."""
    from lftorch.augment import _Batch

    batch, hogels, directions = 64, (5, 5), (3, 3)
    frame = Frame(hogels=5, directions=3, fov_deg=20, size=1.0)
    g = np.random.default_rng(0)
    index = maps.IndexMap.identity(batch, hogels, directions).then(
        FN.window_step(batch, hogels, directions, hogels, 0, 0))  # a step before the run
    pending = _Batch(torch.zeros(batch, 1, 15, 15), None, None, None, FN.Frames(frame, batch), index)
    for _ in range(3):
        swap, reverse = g.random(batch) > 0.5, g.random((batch, 2)) > 0.5
        index = index.then(FN.d4_step(batch, hogels, directions, swap, reverse))
        pending = pending.turned(frame, FN.d4_code(swap, reverse), [None] * batch)
    composed = pending.then(frame, FN.views_step(batch, hogels, directions, directions, 0, 0), [None] * batch).index
    index = index.then(FN.views_step(batch, hogels, directions, directions, 0, 0))
    strides = _integral(directions, 1, 15)
    _same(maps.table_offsets(composed, strides), maps.table_offsets(index, strides))
