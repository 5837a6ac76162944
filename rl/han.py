"""The heterogeneous graph attention (HAN) encoder and its two ablations.

Dense and batched: a :class:`Neighbourhood` holds, for ``T`` target UAV nodes, the
padded features of their neighbours along each meta-path with masks, and every
leading axis is a batch axis (no per-sample Python loops).

For a target UAV ``i`` and a meta-path ``p`` (UAV-UAV or MT-UAV) with neighbours ``j``
(the target itself is always added as a self-loop with zero edge features, so no node
is left without a neighbour), node-level attention with ``H`` heads reads the edge
features:

    h_j = W_type(j) x_j,   g_ij = W_p^e e_ij
    s_ij = LeakyReLU(a_p^src · h_i + a_p^dst · h_j + a_p^e · g_ij)     (per head)
    α_ij = softmax_j(s_ij) over the adjacency,  z_i^p = ELU(Σ_j α_ij (h_j + g_ij))

and semantic-level attention fuses the meta-paths (the paper's q, W_s, b_s):

    w_p = mean_i q · tanh(W_s z_i^p + b_s),   β = softmax_p(w_p),   z_i = Σ_p β_p z_i^p

The output is ``z_i + h_i`` (a residual on the target's projection), ``(..., T, dim)``.

Variants (:data:`VARIANTS`), configurations of the same module:

- ``"full"``: type-specific projections, one attention per meta-path, semantic fusion.
- ``"no-het"`` (w/o heterogeneity): one shared projection for every node (features
  zero-padded to a common width), UAV and MT neighbours as one node type and one
  relation (a single attention over their union), hence nothing to fuse.
- ``"no-fusion"`` (w/o semantic fusion): as ``"full"`` but β fixed to 1/P.
"""

from typing import Any, NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from uavopt.env.observe import HeteroGraph

__all__ = [
    "VARIANTS",
    "HANEncoder",
    "Neighbourhood",
    "global_neighbourhood",
    "local_neighbourhood",
]

VARIANTS = ("full", "no-het", "no-fusion")


class Neighbourhood(NamedTuple):
    """Padded neighbourhoods of ``T`` target UAVs (leading axes ``...`` are batch).

    Attributes:
        self_x: ``(..., T, Fs)`` features of each target UAV.
        uav_x: ``(..., K1, Fu)`` features of the UAV nodes that can be neighbours
            (UAV-UAV path), one set shared by all targets.
        uav_e: ``(..., T, K1, Eu)`` features of those edges.
        uav_mask: ``(..., T, K1)`` bool, true for a real edge.
        mt_x: ``(..., K2, Fm)`` features of the MT nodes (MT-UAV path).
        mt_e: ``(..., T, K2, Em)`` features of those edges.
        mt_mask: ``(..., T, K2)`` bool, true for a real edge.
    """

    self_x: torch.Tensor
    uav_x: torch.Tensor
    uav_e: torch.Tensor
    uav_mask: torch.Tensor
    mt_x: torch.Tensor
    mt_e: torch.Tensor
    mt_mask: torch.Tensor


def global_neighbourhood(graph: HeteroGraph) -> Neighbourhood:
    """The whole slot graph seen from every UAV: ``T = N`` targets, ``K1 = N`` UAV
    neighbours (masked by ``adj_uu``), ``K2 = M_max`` MT neighbours (``adj_mu`` and
    ``mt_mask``). Feature widths 8, 8, 5, 3, 5 (:mod:`uavopt.env.observe`)."""
    u = graph.uav_x
    return Neighbourhood(
        self_x=u,
        uav_x=u,
        uav_e=graph.edge_uu,
        uav_mask=graph.adj_uu.bool(),
        mt_x=graph.mt_x,
        mt_e=graph.edge_mu,
        mt_mask=graph.adj_mu.bool() & graph.mt_mask.bool().unsqueeze(-2),
    )


def local_neighbourhood(obs: torch.Tensor, n_uav: int, n_mt: int) -> Neighbourhood:
    """The ego graph of each agent built from its own observation only.

    Args:
        obs: ``(..., N, obs_dim)`` observations (:func:`uavopt.env.observe.observe`).

    Returns:
        A :class:`Neighbourhood` with ``T = 1`` per agent (batch ``(..., N)``): the
        self block (8), the other UAVs (node feature: link mask; edge: relative
        position, 3) and the MTs (node feature: task size; edge: relative position,
        gain, P_LoS, 5), masked by the observation's own masks. Agent ``i``'s ego
        graph depends on ``obs[..., i, :]`` alone.
    """
    k1 = n_uav - 1
    own = obs[..., :8]
    nb = obs[..., 8 : 8 + 4 * k1].reshape(*obs.shape[:-1], k1, 4)
    mt = obs[..., 8 + 4 * k1 :].reshape(*obs.shape[:-1], n_mt, 7)
    return Neighbourhood(
        self_x=own.unsqueeze(-2),
        uav_x=nb[..., :1],
        uav_e=nb[..., 1:4].unsqueeze(-3),
        uav_mask=(nb[..., 0] > 0.5).unsqueeze(-2),
        mt_x=mt[..., 4:5],
        mt_e=torch.cat([mt[..., 1:4], mt[..., 5:7]], dim=-1).unsqueeze(-3),
        mt_mask=(mt[..., 0] > 0.5).unsqueeze(-2),
    )


class _NodeAttention(nn.Module):
    """Multi-head node-level attention of one meta-path (see the module doc).

    The projection is linear, so scores and the weighted sum run in the neighbours'
    input feature space: a_dst · (W x_j + b) = x_j · (W^T a_dst) + a_dst · b and
    Σ_j α_j (W x_j + b) = W (Σ_j α_j x_j) + b Σ_j α_j, and likewise for the edge
    term W_e e_ij. No ``(..., T, K, D)`` tensor is ever built, which keeps a batch-256
    update cheap on a CPU; the result equals the textbook form.
    """

    def __init__(self, edge_dim: int, dim: int, heads: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim={dim} must be a multiple of heads={heads}")
        self.heads, self.dh = heads, dim // heads
        self.edge = nn.Linear(edge_dim, dim, bias=False)
        scale = self.dh**-0.5
        self.a_src = nn.Parameter(torch.randn(heads, self.dh) * scale)
        self.a_dst = nn.Parameter(torch.randn(heads, self.dh) * scale)
        self.a_edge = nn.Parameter(torch.randn(heads, self.dh) * scale)

    def forward(
        self,
        h_self: torch.Tensor,
        x_nb: torch.Tensor,
        proj: nn.Linear,
        e: torch.Tensor,
        mask: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``h_self (..., T, D)`` projected targets, ``x_nb (..., K, F)`` raw neighbour
        features and their projection ``proj``, ``e (..., T, K, E)``, ``mask (..., T,
        K)`` -> ``z (..., T, D)`` and ``α (..., T, K+1, H)`` (the self-loop last)."""
        h, dh = self.heads, self.dh
        w = proj.weight.view(h, dh, -1)  # (H, dh, F)
        b = proj.bias.view(h, dh)
        w_e = self.edge.weight.view(h, dh, -1)  # (H, dh, E)
        hs = h_self.unflatten(-1, (h, dh))  # (..., T, H, dh)
        s_src = (hs * self.a_src).sum(-1)  # (..., T, H)
        wd = torch.einsum("hdf,hd->fh", w, self.a_dst)
        s_dst = x_nb @ wd + (b * self.a_dst).sum(-1)  # (..., K, H)
        s_edge = e @ torch.einsum("hde,hd->eh", w_e, self.a_edge)  # (..., T, K, H)
        s_nb = s_src.unsqueeze(-2) + s_dst.unsqueeze(-3) + s_edge  # (..., T, K, H)
        s_self = s_src + (hs * self.a_dst).sum(-1)  # the self-loop has no edge features
        s = torch.cat([s_nb, s_self.unsqueeze(-2)], dim=-2)
        keep = torch.cat([mask, torch.ones_like(mask[..., :1])], dim=-1).unsqueeze(-1)
        s = F.leaky_relu(s, 0.2).masked_fill(~keep, float("-inf"))
        alpha = torch.softmax(s, dim=-2)  # (..., T, K+1, H)
        a_nb, a_self = alpha[..., :-1, :], alpha[..., -1, :]
        # weighted sums in input space, as batched matmuls over the K neighbours
        at = a_nb.transpose(-1, -2)  # (..., T, H, K)
        x_bar = (at.flatten(-3, -2) @ x_nb).unflatten(-2, at.shape[-3:-1])  # (..., T, H, F)
        e_bar = at @ e  # (..., T, H, E)
        z = (
            torch.einsum("...hf,hdf->...hd", x_bar, w)
            + a_nb.sum(-2).unsqueeze(-1) * b
            + torch.einsum("...he,hde->...hd", e_bar, w_e)
            + a_self.unsqueeze(-1) * hs
        )
        return F.elu(z.flatten(-2)), alpha


class HANEncoder(nn.Module):
    """HAN encoder over a :class:`Neighbourhood` (see the module doc).

    Args:
        self_dim, uav_dim, mt_dim: node feature widths of the targets, UAV and MT
            neighbours. The targets are UAVs: they share the UAV projection when
            ``self_dim == uav_dim`` (the global graph), else get their own.
        uav_edge_dim, mt_edge_dim: edge feature widths of the two meta-paths.
        dim: embedding width D; heads: attention heads (D % heads == 0).
        variant: one of :data:`VARIANTS`.
    """

    def __init__(
        self,
        self_dim: int,
        uav_dim: int,
        mt_dim: int,
        uav_edge_dim: int,
        mt_edge_dim: int,
        dim: int = 64,
        heads: int = 4,
        variant: str = "full",
    ) -> None:
        super().__init__()
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
        self.variant, self.dim = variant, dim
        if variant == "no-het":
            self.node_width = max(self_dim, uav_dim, mt_dim)
            self.edge_width = max(uav_edge_dim, mt_edge_dim)
            self.proj = nn.Linear(self.node_width, dim)
            self.paths = nn.ModuleDict({"all": _NodeAttention(self.edge_width, dim, heads)})
        else:
            self.proj_uav = nn.Linear(uav_dim, dim)
            self.proj_self = self.proj_uav if self_dim == uav_dim else nn.Linear(self_dim, dim)
            self.proj_mt = nn.Linear(mt_dim, dim)
            self.paths = nn.ModuleDict(
                {
                    "uu": _NodeAttention(uav_edge_dim, dim, heads),
                    "mu": _NodeAttention(mt_edge_dim, dim, heads),
                }
            )
        if variant == "full":
            # semantic-level attention: w_p = mean_i q · tanh(W_s z_i^p + b_s)
            self.sem = nn.Linear(dim, dim)  # W_s, b_s
            self.q = nn.Parameter(torch.randn(dim) * dim**-0.5)

    @staticmethod
    def _pad(x: torch.Tensor, width: int) -> torch.Tensor:
        return F.pad(x, (0, width - x.shape[-1]))

    def forward(
        self, nb: Neighbourhood, return_attention: bool = False
    ) -> torch.Tensor | tuple[torch.Tensor, dict[str, Any]]:
        """Embeddings ``(..., T, dim)`` of the targets.

        With ``return_attention``, also a dict: ``"node"`` maps each meta-path to its
        ``(..., T, K+1, H)`` node-level weights (self-loop last; for ``"no-het"`` one
        path ``"all"`` over the UAV then the MT neighbours) and ``"semantic"`` holds
        the ``(..., P)`` meta-path weights β (fixed 1/P for ``"no-fusion"``, a single
        1 for ``"no-het"``).
        """
        if self.variant == "no-het":
            w, ew = self.node_width, self.edge_width
            h_self = self.proj(self._pad(nb.self_x, w))
            x_nb = torch.cat([self._pad(nb.uav_x, w), self._pad(nb.mt_x, w)], dim=-2)
            e = torch.cat([self._pad(nb.uav_e, ew), self._pad(nb.mt_e, ew)], dim=-2)
            mask = torch.cat([nb.uav_mask, nb.mt_mask], dim=-1)
            z, alpha = self.paths["all"](h_self, x_nb, self.proj, e, mask)
            out = z + h_self
            beta = torch.ones(*z.shape[:-2], 1, dtype=z.dtype, device=z.device)
            att = {"node": {"all": alpha}, "semantic": beta}
            return (out, att) if return_attention else out
        h_self = self.proj_self(nb.self_x)
        z_uu, a_uu = self.paths["uu"](h_self, nb.uav_x, self.proj_uav, nb.uav_e, nb.uav_mask)
        z_mu, a_mu = self.paths["mu"](h_self, nb.mt_x, self.proj_mt, nb.mt_e, nb.mt_mask)
        zs = torch.stack([z_uu, z_mu], dim=-2)  # (..., T, P, D)
        if self.variant == "full":
            w = (torch.tanh(self.sem(zs)) * self.q).sum(-1).mean(-2)  # (..., P)
            # written out: torch.softmax is slow on CPU for many rows of 2 entries
            ex = (w - w.detach().amax(-1, keepdim=True)).exp()
            beta = ex / ex.sum(-1, keepdim=True)
        else:
            beta = torch.full((*zs.shape[:-3], 2), 0.5, dtype=zs.dtype, device=zs.device)
        z = (beta.unsqueeze(-2).unsqueeze(-1) * zs).sum(-2)
        out = z + h_self
        if return_attention:
            return out, {"node": {"uu": a_uu, "mu": a_mu}, "semantic": beta}
        return out
