"""Blobs (cleaning, features, ground contact) and persistent track ids."""

from __future__ import annotations

import cv2
import numpy as np

from services.detector.blobs import BlobExtractor, BlobFeatures, BlobParams
from services.detector.tracking import Tracker


def test_median_filter_removes_salt_and_pepper_but_keeps_the_object() -> None:
    rng = np.random.default_rng(0)
    mask = np.where(rng.random((120, 160)) < 0.03, 255, 0).astype(np.uint8)
    cv2.rectangle(mask, (40, 30), (80, 90), 255, -1)
    ex = BlobExtractor(BlobParams(min_area_px=1, close_ksize=0))
    blobs, _ = ex.extract(ex.clean(mask))
    assert len(blobs) == 1
    assert abs(blobs[0].area_px - 41 * 61) < 60


def test_majority_filter_equals_opencv_median_on_binary_masks() -> None:
    rng = np.random.default_rng(1)
    mask = np.where(rng.random((60, 80)) < 0.4, 255, 0).astype(np.uint8)
    ours = BlobExtractor(BlobParams(close_ksize=0)).clean(mask)
    ref = cv2.medianBlur(mask, 5)
    inner = (slice(2, -2), slice(2, -2))  # the filters treat the border differently
    assert np.array_equal(ours[inner], ref[inner])


def test_contact_point_is_the_lowest_point_not_the_centroid() -> None:
    mask = np.zeros((100, 100), np.uint8)
    pts = np.array([[30, 10], [70, 10], [60, 80], [50, 80]], np.int32)  # a wedge narrowing to the floor
    cv2.fillPoly(mask, [pts], 255)
    ex = BlobExtractor(BlobParams(median_ksize=0, close_ksize=0))
    (blob,), _ = ex.extract(mask)
    assert blob.contact[1] == 80
    assert 50 <= blob.contact[0] <= 60
    assert blob.centroid[1] < 50  # the centroid sits far above the floor


def test_contact_follows_a_rolled_cameras_down_direction() -> None:
    mask = np.zeros((100, 100), np.uint8)
    cv2.rectangle(mask, (20, 20), (60, 40), 255, -1)
    ex = BlobExtractor(BlobParams(median_ksize=0, close_ksize=0, down=(1.0, 0.0)))  # image-down is +u
    (blob,), _ = ex.extract(mask)
    assert blob.contact[0] == 60
    assert abs(blob.contact[1] - 30) < 0.6


def test_closing_joins_an_object_split_by_a_thin_gap() -> None:
    mask = np.zeros((100, 100), np.uint8)
    cv2.rectangle(mask, (20, 20), (45, 60), 255, -1)
    cv2.rectangle(mask, (49, 20), (70, 60), 255, -1)
    for ksize, expected in ((0, 2), (9, 1)):
        ex = BlobExtractor(BlobParams(close_ksize=ksize))
        assert len(ex.extract(ex.clean(mask))[0]) == expected


def _blob(u: float, v: float, size: int = 20) -> BlobFeatures:
    return BlobFeatures(
        0, size * size, (int(u - size / 2), int(v - size / 2), size, size), (u, v), (u, v + size / 2)
    )


def test_track_ids_persist_while_two_objects_move_and_a_new_one_gets_a_new_id() -> None:
    tr = Tracker()
    ids_a, ids_b = set(), set()
    for i in range(30):
        t = int(i * 1e9 / 15)
        blobs = [_blob(20 + 4 * i, 50), _blob(200 - 3 * i, 120)]
        a, b = tr.update(blobs, t)
        ids_a.add(a.track_id)
        ids_b.add(b.track_id)
    assert len(ids_a) == 1 and len(ids_b) == 1 and ids_a != ids_b
    (c,) = tr.update([_blob(300, 300)], int(31 * 1e9 / 15))
    assert c.track_id not in ids_a | ids_b


def test_track_survives_a_short_dropout_and_ends_after_a_long_one() -> None:
    tr = Tracker()
    (a,) = tr.update([_blob(50, 50)], 0)
    (b,) = tr.update([_blob(52, 50)], int(0.5e9))  # missed for half a second in between
    assert b.track_id == a.track_id
    tr.update([], int(2.0e9))
    (c,) = tr.update([_blob(52, 50)], int(2.1e9))
    assert c.track_id != a.track_id
