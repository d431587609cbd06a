"""LZF decompression (liblzf, Marc Lehmann), as PCL's ``DATA binary_compressed`` uses it.

PCL's PCD reader and writer (``pcl::PCDReader``, ``pcl::lzfDecompress``) store the compressed and the
uncompressed size (uint32 each), then one LZF stream of the point data in field-major order; Open3D
writes the same layout.
"""

from __future__ import annotations

__all__ = ["LZFError", "lzf_decompress"]


class LZFError(ValueError):
    """A corrupt LZF stream (internal; readers turn it into a RegistrationError)."""


def lzf_decompress(src: bytes, out_len: int) -> bytes:
    """Decompress an LZF stream (liblzf format, as written by PCL and Open3D).

    The stream is a sequence of tokens: a control byte ``c < 32`` starts a literal run of
    ``c + 1`` bytes; otherwise ``c >> 5`` (plus an extra byte when it is 7, plus 2) is the length
    of a back-reference whose distance is ``(c & 31) << 8 | next byte``, plus 1. Literal runs and
    back-references are copied as slices (overlapping references as a repeated pattern), so the
    cost is one Python step per token, not per byte.

    Parameters
    ----------
    src : bytes
        The compressed stream.
    out_len : int
        The exact decompressed size (PCL stores it beside the stream).

    Returns
    -------
    bytes
        ``out_len`` decompressed bytes.

    Raises
    ------
    LZFError
        (a ``ValueError``) when the stream runs past its end, refers before the start of the
        output, or decompresses to a size other than ``out_len``.
    """
    src = bytes(src)
    n = len(src)
    out = bytearray(out_len)
    view = memoryview(out)
    ip = op = 0
    while ip < n:
        ctrl = src[ip]
        ip += 1
        if ctrl < 32:
            run = ctrl + 1
            if ip + run > n:
                raise LZFError(f"literal run at byte {ip - 1} runs past the end of the stream")
            if op + run > out_len:
                raise LZFError(f"output exceeds the declared {out_len} bytes")
            out[op:op + run] = src[ip:ip + run]
            ip += run
            op += run
            continue
        length = ctrl >> 5
        if length == 7:
            if ip >= n:
                raise LZFError("stream ends inside a back-reference")
            length += src[ip]
            ip += 1
        if ip >= n:
            raise LZFError("stream ends inside a back-reference")
        ref = op - ((ctrl & 0x1F) << 8) - src[ip] - 1
        ip += 1
        length += 2
        if ref < 0:
            raise LZFError(f"back-reference at byte {ip - 2} points before the start of the output")
        if op + length > out_len:
            raise LZFError(f"output exceeds the declared {out_len} bytes")
        dist = op - ref
        if dist >= length:
            view[op:op + length] = view[ref:ref + length]
        else:  # overlapping: the last ``dist`` bytes repeat
            reps = -(-length // dist)
            view[op:op + length] = (bytes(view[ref:op]) * reps)[:length]
        op += length
    if op != out_len:
        raise LZFError(f"stream decompresses to {op} bytes, the header declares {out_len}")
    view.release()
    return bytes(out)
