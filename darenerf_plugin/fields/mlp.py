"""The colour decoder of TensoRF / HexPlane: a 3-layer MLP on features, view direction and their encodings."""

import dataclasses
from collections.abc import Iterator

import torch
from jaxtyping import Float
from torch import Tensor, nn

from darenerf_plugin.configs.checks import at_least
from darenerf_plugin.kernels.regularizers import positional_encoding


@dataclasses.dataclass
class ColorMLPConfig:
    """Colour MLP: [feat, dir, PE(feat), PE(dir)] -> hidden -> hidden -> RGB (sigmoid)."""

    hidden: int = 128
    """Hidden width (supplementary E: "3 layers, hidden dimension 128")."""
    feature_pe: int = 2
    """Frequencies of the feature encoding (TensoRF / HexPlane D-NeRF: 2; HexPlane Plenoptic: 0)."""
    view_pe: int = 2
    """Frequencies of the view-direction encoding."""

    def problems(self) -> Iterator[tuple[str, str]]:
        """A zero-width layer cannot carry colour; negative frequency counts mean nothing."""
        yield from at_least("hidden", self.hidden, 1)
        yield from at_least("feature_pe", self.feature_pe, 0)
        yield from at_least("view_pe", self.view_pe, 0)


class ColorMLP(nn.Module):
    """TensoRF's ``MLPRender_Fea`` / HexPlane's ``General_MLP``: 3 linear layers, ReLU, sigmoid output.

    The input order [feat, dir, PE(feat), PE(dir)] and the zero-initialised last bias follow TensoRF.
    """

    def __init__(self, config: ColorMLPConfig, in_features: int):
        super().__init__()
        self.config = config
        n_in = in_features + 3 + 2 * in_features * config.feature_pe + 2 * 3 * config.view_pe
        self.net = nn.Sequential(
            nn.Linear(n_in, config.hidden), nn.ReLU(inplace=True),
            nn.Linear(config.hidden, config.hidden), nn.ReLU(inplace=True),
            nn.Linear(config.hidden, 3),
        )
        nn.init.constant_(self.net[-1].bias, 0.0)

    def forward(self, feat: Float[Tensor, "p f"], d: Float[Tensor, "p 3"]) -> Float[Tensor, "p 3"]:
        parts = [feat, d]
        if self.config.feature_pe:
            parts.append(positional_encoding(feat, self.config.feature_pe))
        if self.config.view_pe:
            parts.append(positional_encoding(d, self.config.view_pe))
        return torch.sigmoid(self.net(torch.cat(parts, dim=-1)))
