"""A pack of mixture density networks as one batched computation, and Adam over it.

The networks of a pack share their architecture (tendons, hidden width, depth) and may differ
in K. Their parameters are stacked along a leading axis of length M: each trunk layer as
weights (M, in, out) and biases (M, 1, out), the three heads as one layer whose outputs are,
per network, means (3 Kmax), U (6 Kmax) and logits (Kmax), components past a network's own K
zero and its logits there -inf (weight 0, no gradient). A forward pass is one batched matrix
product per layer for all M networks, where M separate networks paid torch's per-operation
overhead M times. :meth:`PackedNetworks.unpack` gives any member back as the plain
:class:`~tdcr_mdn.mdn.model.MixtureDensityNetwork` it was built from, with its trained weights.

:class:`PackAdam` is torch's Adam (its default betas and eps, no weight decay: the same
update, written for stacked tensors) with each network's own step size, a row of the stack
per network, so that networks with their own learning-rate schedules train side by side.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from tdcr_mdn.errors import TdcrError
from tdcr_mdn.mdn.model import MixtureDensityNetwork

HEAD_FIELDS = (("means", 3), ("precision", 6), ("logits", 1))  # outputs per component


class PackedNetworks:
    """M networks' parameters stacked (see the module's docstring); ``parameters`` are leaf
    tensors with gradients, the trunk's layers then the heads' weight and bias."""

    def __init__(self, networks: Sequence[MixtureDensityNetwork]):
        if not networks:
            raise TdcrError("a pack needs at least one network")
        shapes = {_architecture(net) for net in networks}
        if len(shapes) > 1:
            raise TdcrError(f"a pack's networks must share tendons, hidden and depth: {shapes}")
        self.components = np.array([net.components for net in networks], np.int64)
        self.kmax = int(self.components.max())
        trunk = [
            [layer for layer in net.trunk if isinstance(layer, torch.nn.Linear)] for net in networks
        ]
        self.parameters: list[torch.Tensor] = []
        for depth in range(len(trunk[0])):
            layers = [net_layers[depth] for net_layers in trunk]
            self.parameters.append(torch.stack([lay.weight.detach().T for lay in layers]))
            self.parameters.append(torch.stack([lay.bias.detach()[None] for lay in layers]))
        head_weights, head_biases = zip(*(self._head(net) for net in networks), strict=True)
        self.parameters += [torch.stack(head_weights), torch.stack(head_biases)]
        for p in self.parameters:
            p.requires_grad_(True)
        mask = torch.zeros(len(networks), 1, self.kmax)
        for m, k in enumerate(self.components):
            mask[m, :, k:] = -torch.inf
        self.logit_mask = mask

    def _head(self, net: MixtureDensityNetwork) -> tuple[torch.Tensor, torch.Tensor]:
        """One network's three heads as one (hidden, 10 Kmax) weight and (1, 10 Kmax) bias."""
        k, hidden = net.components, net.means.in_features
        weight = torch.zeros(hidden, 10 * self.kmax)
        bias = torch.zeros(1, 10 * self.kmax)
        column = 0
        for name, per_component in HEAD_FIELDS:
            layer = getattr(net, name)
            width = per_component * k
            weight[:, column : column + width] = layer.weight.detach().T
            bias[0, column : column + width] = layer.bias.detach()
            column += per_component * self.kmax
        return weight, bias

    def __len__(self) -> int:
        return len(self.components)

    def forward(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Inputs (M, B, n_tendons) scaled -> log weights (M, B, Kmax), means (M, B, Kmax, 3),
        U (M, B, Kmax, 6), in each network's normalised frame."""
        h = inputs
        params = self.parameters
        for i in range(0, len(params) - 2, 2):
            h = torch.nn.functional.silu(torch.baddbmm(params[i + 1], h, params[i]))
        out = torch.baddbmm(params[-1], h, params[-2])
        m, b, k = out.shape[0], out.shape[1], self.kmax
        means = out[..., : 3 * k].reshape(m, b, k, 3)
        u = out[..., 3 * k : 9 * k].reshape(m, b, k, 6)
        log_weights = torch.log_softmax(out[..., 9 * k :] + self.logit_mask, dim=-1)
        return log_weights, means, u

    def keep(self, rows: Sequence[int]) -> None:
        """Keep only the networks ``rows`` (in that order), as new leaf tensors."""
        index = torch.as_tensor(list(rows), dtype=torch.long)
        self.parameters = [p.detach()[index].requires_grad_(True) for p in self.parameters]
        self.logit_mask = self.logit_mask[index]
        self.components = self.components[index.numpy()]

    def state(self, row: int) -> list[torch.Tensor]:
        """A copy of network ``row``'s stacked parameters (for :meth:`unpack`)."""
        return [p.detach()[row].clone() for p in self.parameters]

    def unpack(self, state: list[torch.Tensor], network: MixtureDensityNetwork) -> None:
        """Copy a member's parameters ``state`` (from :meth:`state`) into ``network``, the
        MixtureDensityNetwork it was packed from (its K and architecture), in place."""
        k = network.components
        linears = [layer for layer in network.trunk if isinstance(layer, torch.nn.Linear)]
        with torch.no_grad():
            for i, layer in enumerate(linears):
                layer.weight.copy_(state[2 * i].T)
                layer.bias.copy_(state[2 * i + 1][0])
            weight, bias = state[-2], state[-1]
            column = 0
            for name, per_component in HEAD_FIELDS:
                layer = getattr(network, name)
                width = per_component * k
                layer.weight.copy_(weight[:, column : column + width].T)
                layer.bias.copy_(bias[0, column : column + width])
                column += per_component * self.kmax
        network.eval()


def _architecture(net: MixtureDensityNetwork) -> tuple[int, int, int]:
    linears = [layer for layer in net.trunk if isinstance(layer, torch.nn.Linear)]
    return linears[0].in_features, linears[0].out_features, len(linears)


class PackAdam:
    """Adam over a pack's stacked parameters, network m at step size ``rates[m]``: per element,
    m_t = b1 m + (1 - b1) g, v_t = b2 v + (1 - b2) g^2,
    p -= lr / (1 - b1^t) * m_t / (sqrt(v_t) / sqrt(1 - b2^t) + eps), as torch.optim.Adam
    (betas 0.9, 0.999, eps 1e-8) computes it."""

    BETA1, BETA2, EPS = 0.9, 0.999, 1e-8

    def __init__(self, pack: PackedNetworks):
        self.pack = pack
        self.steps = 0
        self.first = [torch.zeros_like(p) for p in pack.parameters]
        self.second = [torch.zeros_like(p) for p in pack.parameters]

    @torch.no_grad()
    def step(self, rates: torch.Tensor) -> None:
        """One update with each network's step size (M,) and the gradients in the pack's
        parameters (cleared after)."""
        self.steps += 1
        correction1 = 1.0 - self.BETA1**self.steps
        root_correction2 = (1.0 - self.BETA2**self.steps) ** 0.5
        size = (rates / correction1).to(torch.float32)[:, None, None]
        for p, first, second in zip(self.pack.parameters, self.first, self.second, strict=True):
            grad = p.grad
            first.lerp_(grad, 1.0 - self.BETA1)
            second.mul_(self.BETA2).addcmul_(grad, grad, value=1.0 - self.BETA2)
            denominator = (second.sqrt() / root_correction2).add_(self.EPS)
            p.sub_(size * first / denominator)
            p.grad = None

    def keep(self, rows: Sequence[int]) -> None:
        """Follow :meth:`PackedNetworks.keep` (call it after the pack's)."""
        index = torch.as_tensor(list(rows), dtype=torch.long)
        self.first = [t[index] for t in self.first]
        self.second = [t[index] for t in self.second]
