"""Evaluation truth: instances matched to scene bodies by mask IoU, one body each."""

from __future__ import annotations

import numpy as np

from flowgrasp.eval.truth import match_bodies


def test_each_instance_takes_the_body_it_overlaps_most_and_each_body_is_taken_once():
    seg = np.zeros((4, 8), dtype=np.int32)
    seg[:, 0:4], seg[:, 4:8] = 7, 9
    labels = np.zeros_like(seg)
    labels[:, 0:4] = 1  # exactly body 7
    labels[:, 4:7] = 2  # three quarters of body 9
    labels[:, 7] = 3  # the rest of body 9, IoU 0.25
    assert match_bodies(labels, seg, [7, 9]) == {1: 7, 2: 9}
    assert match_bodies(labels, seg, [7, 9], min_iou=0.2) == {1: 7, 2: 9}
    # Two halves of body 7, IoU 0.5 each: one of them gets it, the other nothing.
    labels[:, 0:2], labels[:, 2:4] = 1, 4
    matched = match_bodies(labels, seg, [7, 9])
    assert sorted(matched.values()) == [7, 9] and matched[2] == 9
    assert len({1, 4} & set(matched)) == 1


def test_nothing_matches_without_instances_or_bodies():
    seg = np.full((3, 3), 5, dtype=np.int32)
    assert match_bodies(np.zeros((3, 3), np.int32), seg, [5]) == {}
    assert match_bodies(np.ones((3, 3), np.int32), seg, []) == {}
