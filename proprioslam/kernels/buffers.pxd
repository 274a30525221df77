# cython: language_level=3
"""Raw C-contiguous buffers of numpy arrays for the kernels (kernels/match.pyx, contour.pyx).

Why not typed memoryviews: those kernels are called thousands of times on small arrays, and
acquiring a memoryview costs ~1 us per array, more than the loops. `_acquire` checks the
dtype and dimensions and gives the data pointer; `_release` gives every buffer back.
"""

from cpython.buffer cimport (
    PyBUF_C_CONTIGUOUS,
    PyBUF_FORMAT,
    PyBUF_WRITABLE,
    PyBuffer_Release,
    PyObject_GetBuffer,
)

cdef enum:
    _MAX_BUFFERS = 24


cdef struct _Buffers:
    Py_buffer view[_MAX_BUFFERS]
    int n


cdef inline int _acquire(
    _Buffers* bufs, object obj, char kind, int ndim, bint writable, void** data
) except -1:
    """C-contiguous buffer of ``obj``: kind 'd' float64, 'i' int64, '?' bool; released by
    `_release`. Its shape is ``bufs.view[bufs.n - 1].shape``."""
    cdef Py_buffer* view = &bufs.view[bufs.n]
    cdef int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT
    cdef const char* fmt
    cdef char c
    cdef bint ok
    if bufs.n >= _MAX_BUFFERS:
        raise RuntimeError("too many buffers")
    if writable:
        flags |= PyBUF_WRITABLE
    PyObject_GetBuffer(obj, view, flags)
    bufs.n += 1
    fmt = view.format
    if fmt[0] == b"@" or fmt[0] == b"=" or fmt[0] == b"<":
        fmt += 1
    c = fmt[0]
    if kind == b"d":
        ok = c == b"d" and view.itemsize == 8
    elif kind == b"i":
        ok = (c == b"l" or c == b"q") and view.itemsize == 8
    else:
        ok = c == b"?" and view.itemsize == 1
    if not ok or fmt[1] != 0:
        raise TypeError(
            f"expected a {dict(d='float64', i='int64').get(chr(kind), 'bool')} array, "
            f"got format {view.format.decode()!r}"
        )
    if view.ndim != ndim:
        raise ValueError(f"expected a {ndim}-d array, got {view.ndim}-d")
    data[0] = view.buf
    return 0


cdef inline Py_ssize_t _dim(_Buffers* bufs, int i) noexcept:
    """Length of axis ``i`` of the last acquired buffer."""
    return bufs.view[bufs.n - 1].shape[i]


cdef inline void _release(_Buffers* bufs) noexcept:
    cdef int i
    for i in range(bufs.n):
        PyBuffer_Release(&bufs.view[i])
    bufs.n = 0
