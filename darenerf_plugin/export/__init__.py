"""The compressed model file of DaReNeRF-S: 6-8-bit coefficients, entropy-coded masks, fp16 networks.

:mod:`codec` holds the byte-level codecs, :mod:`model_file` the versioned file format (writing and loading a
model), :mod:`evaluation` the size and PSNR numbers ``darenerf-eval`` reports for it.
"""

from darenerf_plugin.export.model_file import (
    MAGIC,
    SUFFIX,
    VERSION,
    ExportOptions,
    ExportSummary,
    ModelFile,
    load_model_file,
    read_model_file,
    write_model_file,
)

__all__ = ["MAGIC", "SUFFIX", "VERSION", "ExportOptions", "ExportSummary", "ModelFile", "load_model_file",
           "read_model_file", "write_model_file"]
