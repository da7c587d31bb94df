"""An image's grey levels: a file or an array -> (H, W) grey in [0, 1], with clear errors for bad files.

`_grey` converts 8- and 16-bit colour a channel at a time (a 36 MP photo never exists as (H, W, 3) floats);
`_grey_u8` has Pillow convert 8-bit colour to uint8 grey in C, for images too large for floats.
"""

from __future__ import annotations

import os
import warnings

import numpy as np

SIGNATURES = {b"\x89PNG\r\n\x1a\n": "PNG", b"\xff\xd8\xff": "JPEG", b"II*\x00": "TIFF", b"MM\x00*": "TIFF",
              b"BM": "BMP", b"GIF8": "GIF"}


def _read(path) -> np.ndarray:
    """The pixels of an image file, or a ValueError that says what is wrong with the file itself."""
    name = os.fspath(path)
    if isinstance(name, bytes):
        name = os.fsdecode(name)
    if not os.path.exists(name):
        raise ValueError(f"cannot read image {name!r}: no such file")
    if os.path.isdir(name):
        raise ValueError(f"cannot read image {name!r}: it is a folder, not an image file")
    size = os.path.getsize(name)
    if size == 0:
        raise ValueError(f"cannot read image {name!r}: the file is empty (0 bytes)")
    with open(name, "rb") as fh:
        head = fh.read(16)
    kind = next((k for sig, k in SIGNATURES.items() if head.startswith(sig)), None)
    if kind in ("JPEG", "PNG"):  # Pillow decodes these without imageio's copies (a 36 MP photo is 108 MB as RGB)
        from PIL import Image

        try:
            with Image.open(name) as im:
                if im.mode in ("RGB", "L"):
                    return np.asarray(im)
        except Exception:  # noqa: S110 - a damaged file gets skimage's try and its message below
            pass
    from skimage import io

    try:
        with warnings.catch_warnings():  # imageio's legacy plugins warn about themselves while it probes
            warnings.simplefilter("ignore", DeprecationWarning)
            return io.imread(name)
    except Exception as exc:  # imageio's own messages suggest plugins to pip-install: say what is wrong instead
        if kind is None:
            raise ValueError(f"cannot read image {name!r}: not an image file skimage can decode: its {size} bytes "
                             f"start with {head[:12]!r}, which is no PNG, JPEG, TIFF, BMP or GIF signature "
                             f"(a text or data file given as the image?)") from None
        reason = str(exc).splitlines()[0].strip() if str(exc).strip() else type(exc).__name__
        raise ValueError(f"cannot read image {name!r}: it starts as a {kind} file but its {size} bytes do not "
                         f"decode (truncated or damaged?): {type(exc).__name__}: {reason}") from None


RGB_TO_GREY = (0.2125, 0.7154, 0.0721)  # skimage's rgb2gray (ITU-R BT.709 luma)


def _grey(image, dtype=np.float64) -> np.ndarray:
    """(H, W) grey levels in [0, 1] of `dtype`; 8- and 16-bit colour is converted a channel at a time, so that
    a 36 MP photo never exists as (H, W, 3) floats."""
    if isinstance(image, (str, bytes)) or hasattr(image, "__fspath__"):
        image = _read(image)
    arr = np.asarray(image)
    if arr.dtype == object or arr.size == 0:
        raise ValueError(f"image must be a non-empty numeric array, got dtype {arr.dtype} shape {arr.shape}")
    if arr.ndim == 3 and arr.shape[-1] >= 3 and arr.dtype in (np.uint8, np.uint16):
        scale = 1.0 / np.iinfo(arr.dtype).max
        img = arr[..., 0].astype(dtype) * dtype(RGB_TO_GREY[0] * scale)
        for k in (1, 2):
            img += arr[..., k].astype(dtype) * dtype(RGB_TO_GREY[k] * scale)
    else:
        from skimage.color import rgb2gray
        from skimage.util import img_as_float

        img = img_as_float(arr.astype(np.float64) if arr.dtype == bool else arr)
        if img.ndim == 3:
            img = rgb2gray(img[..., :3]) if img.shape[-1] >= 3 else img[..., 0]
    if img.ndim != 2:
        raise ValueError(f"image must be 2-D grey or RGB(A), got shape {arr.shape}")
    img = np.asarray(img, dtype=dtype)
    if not np.isfinite(img).all():
        raise ValueError("image has NaN or inf grey levels")
    return img


def _pixels_of(image) -> int:
    """rows x cols of an image file (from its header) or array, without decoding it; 0 if unknown."""
    if isinstance(image, (str, bytes)) or hasattr(image, "__fspath__"):
        try:
            from PIL import Image

            with Image.open(os.fspath(image)) as im:
                return int(im.size[0] * im.size[1])
        except Exception:  # not for Pillow: _read says what is wrong with it
            return 0
    shape = np.shape(image)
    return int(shape[0] * shape[1]) if len(shape) >= 2 else 0


def _grey_u8(image) -> np.ndarray | None:
    """(H, W) uint8 grey (BT.709 luma, as `_grey`) of an 8-bit RGB or grey file or array, converted by Pillow in
    C (a 36 MP photo: 36 MB, against 144 MB as float32 and 864 MB as float64 RGB); None for anything else."""
    from PIL import Image

    try:
        if isinstance(image, (str, bytes)) or hasattr(image, "__fspath__"):
            with Image.open(os.fspath(image)) as im:
                if im.mode not in ("RGB", "L"):
                    return None
                im.load()
                return np.asarray(im if im.mode == "L" else im.convert("L", matrix=(*RGB_TO_GREY, 0.0)))
        arr = np.asarray(image)
        if arr.dtype != np.uint8 or not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[-1] in (3, 4))):
            return None
        if arr.ndim == 2:
            return arr
        im = Image.fromarray(np.ascontiguousarray(arr[..., :3]))
        return np.asarray(im.convert("L", matrix=(*RGB_TO_GREY, 0.0)))
    except Exception:  # Pillow cannot: `_grey` reads it or says what is wrong
        return None
