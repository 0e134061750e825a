"""A contact sheet: labelled images in a grid, for looking at many views of a scene at once."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

LABEL_BG = (32, 32, 32)
LABEL_FG = (235, 235, 235)


def contact_sheet(
    images: Sequence[tuple[str, np.ndarray]],
    columns: int = 3,
    tile: tuple[int, int] | None = None,
    gap: int = 4,
) -> np.ndarray:
    """A BGR grid of (label, image) pairs, each image scaled to fit one tile (the first image's size
    unless `tile` = (width, height) is given) and centred on it, its label in a strip above."""
    if not images:
        raise ValueError("a contact sheet needs at least one image")
    tw, th = tile or (images[0][1].shape[1], images[0][1].shape[0])
    strip = max(14, th // 11)
    rows = (len(images) + columns - 1) // columns
    sheet = np.full((rows * (th + strip + gap) + gap, columns * (tw + gap) + gap, 3), 18, np.uint8)
    scale_text = strip / 30.0
    for k, (label, img) in enumerate(images):
        r, c = divmod(k, columns)
        x0, y0 = gap + c * (tw + gap), gap + r * (th + strip + gap)
        sheet[y0 : y0 + strip, x0 : x0 + tw] = LABEL_BG
        at = (x0 + 6, y0 + int(strip * 0.75))
        cv2.putText(sheet, label, at, cv2.FONT_HERSHEY_SIMPLEX, scale_text, LABEL_FG, 1, cv2.LINE_AA)
        h, w = img.shape[:2]
        s = min(tw / w, th / h)
        # Enlarge by nearest neighbour, so a low-resolution view shows as the low-resolution view it is.
        how = cv2.INTER_NEAREST if s > 1 else cv2.INTER_AREA
        fitted = cv2.resize(img, (max(1, round(w * s)), max(1, round(h * s))), interpolation=how)
        fh, fw = fitted.shape[:2]
        oy, ox = y0 + strip + (th - fh) // 2, x0 + (tw - fw) // 2
        sheet[oy : oy + fh, ox : ox + fw] = fitted
    return sheet
