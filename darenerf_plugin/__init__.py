"""darenerf: DaReNeRF (CVPR 2024) and its HexPlane / TensoRF baselines in one plugin-based pipeline.

The core lives here; methods and dataparsers are registered through entry points (groups
``darenerf.methods``, ``darenerf.dataparsers``, ``darenerf.fields``, ``darenerf.planes``,
``darenerf.models``, ``darenerf.datamanagers``), exactly as a third-party plugin would register its own.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
