"""2-D dual-tree complex wavelet transform (DTCWT) in PyTorch: the storage transform of DaReNeRF's feature planes.

A pure-function API (:func:`dtcwt_forward`, :func:`dtcwt_inverse`) and thin modules (:class:`DTCWTForward`,
:class:`DTCWTInverse`), matching the ``dtcwt`` NumPy reference (Kingsbury's algorithm) to float64 rounding, with
pytorch_wavelets' tensor layout. The runtime depends on torch only.

>>> import torch
>>> from darenerf_plugin.wavelets import dtcwt_forward, dtcwt_inverse
>>> x = torch.randn(1, 8, 64, 64, dtype=torch.float64)
>>> lowpass, highpasses = dtcwt_forward(x, levels=1, biort="near_sym_a")
>>> tuple(lowpass.shape), tuple(highpasses[0].shape)
((1, 8, 64, 64), (1, 8, 6, 32, 32, 2))
>>> bool(torch.allclose(dtcwt_inverse(lowpass, highpasses), x))
True
"""

from darenerf_plugin.wavelets.filters import (
    BIORT_NAMES,
    DEFAULT_BIORT,
    DEFAULT_QSHIFT,
    QSHIFT_NAMES,
    Biort,
    BiortFilters,
    QShift,
    QShiftFilters,
    get_biort,
    get_qshift,
)
from darenerf_plugin.wavelets.modules import DTCWTForward, DTCWTInverse
from darenerf_plugin.wavelets.transform import dtcwt_forward, dtcwt_inverse, highpass_shapes

__all__ = [
    "BIORT_NAMES",
    "DEFAULT_BIORT",
    "DEFAULT_QSHIFT",
    "QSHIFT_NAMES",
    "Biort",
    "BiortFilters",
    "DTCWTForward",
    "DTCWTInverse",
    "QShift",
    "QShiftFilters",
    "dtcwt_forward",
    "dtcwt_inverse",
    "get_biort",
    "get_qshift",
    "highpass_shapes",
]
