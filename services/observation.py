"""What a policy sees, built the same way for training data and for live inference.

The converter (recorder/convert.py) and the policy server both use these, so a
checkpoint sees at run time exactly the preprocessing it was trained on.
"""

from __future__ import annotations

import cv2
import numpy as np

from schemas.images import image_problem, jpeg_size

WRENCH_NAMES = ("force_x", "force_y", "force_z", "torque_x", "torque_y", "torque_z")


class ImageError(ValueError):
    pass


def state_vector(layout: str, joints, force, torque) -> tuple[np.ndarray, np.ndarray | None]:
    """(observation.state, observation.environment_state or None) for a dataset layout."""
    q = np.asarray(joints, dtype=np.float32)
    w = np.concatenate([np.asarray(force, np.float32), np.asarray(torque, np.float32)])
    if layout == "ftact":
        return np.concatenate([q, w]), None
    if layout == "ftact_env":
        return q, w
    return q, None


def decode_image(data: bytes, size: tuple[int, int]) -> np.ndarray:
    """JPEG -> RGB uint8 at (h, w). The head panorama is squeezed to 4:3, as the paper does.

    The frame header is read first (schemas.images); an image without one, or larger
    than a camera gives, is refused (ImageError) without decoding. libjpeg decodes at
    1/2, 1/4 or 1/8 scale for a fraction of the cost, so a small target is decoded at
    the smallest scale that still covers it, then resized.
    """
    h, w = size
    problem = image_problem(data, "jpeg")
    if problem is not None:
        raise ImageError(problem)
    src = jpeg_size(data)
    buf = np.frombuffer(data, np.uint8)
    flag = cv2.IMREAD_COLOR
    for factor, reduced in (
        (8, cv2.IMREAD_REDUCED_COLOR_8),
        (4, cv2.IMREAD_REDUCED_COLOR_4),
        (2, cv2.IMREAD_REDUCED_COLOR_2),
    ):
        if src[0] // factor >= h and src[1] // factor >= w:
            flag = reduced
            break
    img = cv2.imdecode(buf, flag)
    if img is None:
        raise ImageError("an image does not decode")
    if img.shape[:2] != (h, w):
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
