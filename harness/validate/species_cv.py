"""Leave-species-out folds: held-out leaves belong to species the calibration never saw.

A calibration of specific absorption coefficients (:mod:`harness.loop.calibration`)
is judged on leaves left out of it.  Leaves of one species share structure and
pigment ratios, so a fold that splits a species would test on near-copies of its
training leaves; here no species is ever split.  The dominant species (in ANGERS
about two thirds of the leaves are *Acer pseudoplatanus*) is a fold of its own, and
the other species are dealt to ``n_other`` folds: species sorted by leaf count
(largest first, ties by name), each put into the fold that holds the fewest leaves
so far (ties: the lower fold number).  The result depends only on the species
labels, never on their order or on a random seed.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = ["SpeciesFold", "species_folds"]


@dataclass(frozen=True)
class SpeciesFold:
    """One fold: its name, the species it holds and the indices of their leaves (ascending)."""

    name: str
    species: tuple[str, ...]
    indices: tuple[int, ...]

    def __len__(self) -> int:
        return len(self.indices)


def species_folds(species: Sequence[str], n_other: int = 4, own_fold: str | None = None) -> tuple[SpeciesFold, ...]:
    """Leave-species-out folds of leaves labelled ``species``.

    Parameters
    ----------
    species : sequence of str
        The species of each leaf (any non-empty label).
    n_other : int
        Folds for the species other than ``own_fold`` (at most their number).
    own_fold : str, optional
        The species that is a fold of its own; default the most common one (ties: the
        first by name).  ``""`` puts every species in the ``n_other`` folds.

    Returns
    -------
    tuple of SpeciesFold
        The own species' fold first (named after it), then ``other-1`` ... ``other-k``;
        together they hold every leaf once.

    Raises
    ------
    ValueError
        An empty or missing label, ``n_other`` < 1, or ``own_fold`` naming no leaf's species.
    """
    labels = [str(s).strip() if s is not None else "" for s in species]
    if not labels:
        raise ValueError("no leaves to fold")
    if any(not s for s in labels):
        raise ValueError(f"leaf {labels.index('')} has no species label")
    if n_other < 1:
        raise ValueError(f"n_other must be >= 1, got {n_other}")
    counts = Counter(labels)
    if own_fold is None:
        own_fold = min(counts, key=lambda s: (-counts[s], s))
    if own_fold and own_fold not in counts:
        raise ValueError(f"no leaf is of species {own_fold!r}")
    index = np.arange(len(labels))
    folds = []
    if own_fold:
        folds.append(SpeciesFold(own_fold, (own_fold,), tuple(int(i) for i in index[np.array(labels) == own_fold])))
    others = sorted((s for s in counts if s != own_fold), key=lambda s: (-counts[s], s))
    k = min(n_other, len(others))
    members: list[list[str]] = [[] for _ in range(k)]
    sizes = [0] * k
    for s in others:
        j = min(range(k), key=lambda m: (sizes[m], m))
        members[j].append(s)
        sizes[j] += counts[s]
    for j, group in enumerate(members):
        chosen = set(group)
        folds.append(SpeciesFold(f"other-{j + 1}", tuple(sorted(group)),
                                 tuple(i for i, s in enumerate(labels) if s in chosen)))
    return tuple(folds)
