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

The encoder, its ablations and the packing of its inputs stay together (about 440
lines): they share one batched attention.
"""

from typing import Any, NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from uavopt.env.observe import (
    EDGE_FEATURES,
    MT_FEATURES,
    OBS_MT_FEATURES,
    OBS_NEIGHBOUR_FEATURES,
    UAV_FEATURES,
    HeteroGraph,
)

# defined beside the configs, which must not import torch (the CLI loads them at
# start-up); re-exported here, where the variants are built
from .config import VARIANTS

__all__ = [
    "VARIANTS",
    "HANEncoder",
    "Neighbourhood",
    "PackedNeighbourhood",
    "global_neighbourhood",
    "local_neighbourhood",
]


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


def _at(names: tuple[str, ...], *keys: str) -> list[int]:
    return [names.index(k) for k in keys]


# the ego graph's entries, by name, in the observation's blocks
_NB_MASK = OBS_NEIGHBOUR_FEATURES.index("mask")
_NB_NODE = _at(OBS_NEIGHBOUR_FEATURES, "mask")  # a neighbour's node feature: its link
_NB_EDGE = _at(OBS_NEIGHBOUR_FEATURES, "dx", "dy", "dz")
_MT_MASK = OBS_MT_FEATURES.index("mask")
_MT_NODE = _at(OBS_MT_FEATURES, "task")
_MT_TASK = OBS_MT_FEATURES.index("task")
_MT_EDGE = _at(OBS_MT_FEATURES, "dx", "dy", "dz", "gain", "p_los")
#: (self, UAV node, MT node, UAV edge, MT edge) feature sizes of the ego graph: the
#: actor's :class:`HANEncoder` sizes
EGO_DIMS = (len(UAV_FEATURES), len(_NB_NODE), len(_MT_NODE), len(_NB_EDGE), len(_MT_EDGE))
#: the same sizes of the slot's global graph (:class:`uavopt.env.observe.HeteroGraph`):
#: the critic's :class:`HANEncoder` sizes
GRAPH_DIMS = (len(UAV_FEATURES), len(UAV_FEATURES), len(MT_FEATURES),
              len(EDGE_FEATURES), len(EDGE_FEATURES))  # fmt: skip


def local_neighbourhood(
    obs: torch.Tensor, n_uav: int, n_mt: int, attend_all: bool = False
) -> Neighbourhood:
    """The ego graph of each agent built from its own observation only.

    Args:
        obs: ``(..., N, obs_dim)`` observations (:func:`uavopt.env.observe.observe`).
        attend_all: the MT edges are every MT whose block is filled (task > 0:
            with ``observe_all``, every MT), not only the covered ones (the mask).

    Returns:
        A :class:`Neighbourhood` with ``T = 1`` per agent (batch ``(..., N)``): the
        self block (8), the other UAVs (node feature: link mask; edge: relative
        position, 3) and the MTs (node feature: task size; edge: relative position,
        gain, P_LoS, 5), masked by the observation's own masks. Agent ``i``'s ego
        graph depends on ``obs[..., i, :]`` alone.
    """
    k1 = n_uav - 1
    u, b, c = len(UAV_FEATURES), len(OBS_NEIGHBOUR_FEATURES), len(OBS_MT_FEATURES)
    own = obs[..., :u]
    nb = obs[..., u : u + b * k1].reshape(*obs.shape[:-1], k1, b)
    mt = obs[..., u + b * k1 :].reshape(*obs.shape[:-1], n_mt, c)
    mt_mask = mt[..., _MT_MASK] > 0.5
    if attend_all:
        mt_mask = mt_mask | (mt[..., _MT_TASK] > 0)
    return Neighbourhood(
        self_x=own.unsqueeze(-2),
        uav_x=nb[..., _NB_NODE],
        uav_e=nb[..., _NB_EDGE].unsqueeze(-3),
        uav_mask=(nb[..., _NB_MASK] > 0.5).unsqueeze(-2),
        mt_x=mt[..., _MT_NODE],
        mt_e=mt[..., _MT_EDGE].unsqueeze(-3),
        mt_mask=mt_mask.unsqueeze(-2),
    )


class _NodeAttention(nn.Module):
    """The parameters of one meta-path's multi-head node-level attention (see the
    module doc): the edge projection ``W_p^e`` and the score vectors ``a_p^src``,
    ``a_p^dst``, ``a_p^e`` (``(H, dh)`` each). :class:`HANEncoder` evaluates every
    meta-path at once from these."""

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


class PackedNeighbourhood(NamedTuple):
    """A :class:`Neighbourhood` laid out for :meth:`HANEncoder.forward` (data only,
    no parameters: build it once with :meth:`HANEncoder.pack` and reuse it).

    Every meta-path ``p`` gets ``K = max_p K_p`` neighbour slots per target (its
    ``K_p`` neighbours, then masked padding); the self-loop comes after them, at slot
    ``K``. A neighbour slot is one row ``u = [x_j, e_ij, 1, 0...]`` of width ``C``, so
    that its message ``W_p x_j + b_p + W_p^e e_ij`` is the matrix product ``u M_p``
    and its score (less the target's ``a^src`` term) ``u s_p``.

    Attributes:
        self_x: ``(B, T, Fs)`` target features (batch axes flattened into ``B``).
        u: ``(P, B, T, K, C)`` the neighbour rows (zero in the padding).
        bias: ``(P, K + 1, B, T, 1)`` 0 for a real edge and the self-loop, ``-inf``
            for a missing edge or padding (added to the scores before the softmax).
        batch: the original leading batch shape.
        sizes: ``K_p`` of every meta-path.
    """

    self_x: torch.Tensor
    u: torch.Tensor
    bias: torch.Tensor
    batch: tuple[int, ...]
    sizes: tuple[int, ...]


class HANEncoder(nn.Module):
    """HAN encoder over a :class:`Neighbourhood` (see the module doc).

    Args:
        self_dim, uav_dim, mt_dim: node feature widths of the targets, UAV and MT
            neighbours. The targets are UAVs: they share the UAV projection when
            ``self_dim == uav_dim`` (the global graph), else get their own.
        uav_edge_dim, mt_edge_dim: edge feature widths of the two meta-paths.
        dim: embedding width D; heads: attention heads (D % heads == 0).
        variant: one of :data:`VARIANTS`.

    Evaluation (all meta-paths and heads at once, no Python loop over either): the
    projections are linear, so scores and weighted sums run on the neighbour rows
    ``u`` of a :class:`PackedNeighbourhood`: with ``α`` the masked softmax of the
    scores, ``z_p = ELU((Σ_j α_j u_j) M_p + α_self h_i)`` per head, which equals the
    textbook ``ELU(Σ_j α_j (h_j + g_ij) + α_self h_i)``; no ``(..., T, K, D)`` tensor
    is built.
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
        if dim % heads:
            raise ValueError(f"dim={dim} must be a multiple of heads={heads}")
        self.variant, self.dim = variant, dim
        self.heads, self.dh = heads, dim // heads
        if variant == "no-het":
            self.node_width = max(self_dim, uav_dim, mt_dim)
            self.edge_width = max(uav_edge_dim, mt_edge_dim)
            self.proj = nn.Linear(self.node_width, dim)
            self.paths = nn.ModuleDict({"all": _NodeAttention(self.edge_width, dim, heads)})
            widths = [(self.node_width, self.edge_width)]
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
            widths = [(uav_dim, uav_edge_dim), (mt_dim, mt_edge_dim)]
        if variant == "full":
            # semantic-level attention: w_p = mean_i q · tanh(W_s z_i^p + b_s)
            self.sem = nn.Linear(dim, dim)  # W_s, b_s
            self.q = nn.Parameter(torch.randn(dim) * dim**-0.5)
        # neighbour row layout of path p: [x_j (F_p), e_ij (E_p), 1, zero padding]
        self._widths = widths
        self._min_width = max(f + e + 1 for f, e in widths)
        # (H, 1, D): true where embedding column d belongs to head h
        head_of = torch.arange(dim).div(self.dh, rounding_mode="floor")
        block = (head_of == torch.arange(heads)[:, None]).float()
        self.register_buffer("_block", block.unsqueeze(1), persistent=False)
        self._edge_rows_cache: dict[tuple[int, str], torch.Tensor] = {}

    @staticmethod
    def _pad(x: torch.Tensor, width: int) -> torch.Tensor:
        return F.pad(x, (0, width - x.shape[-1]))

    def _edge_rows(self, c: int, device: torch.device) -> torch.Tensor:
        """``(P, C, 1)`` bool: the rows of each path's row layout that hold edge
        features (built once per width and device)."""
        key = (c, str(device))
        if key not in self._edge_rows_cache:
            rows = torch.zeros(len(self._widths), c, 1, dtype=torch.bool)
            for p, (f, e) in enumerate(self._widths):
                rows[p, f : f + e] = True
            self._edge_rows_cache[key] = rows.to(device)
        return self._edge_rows_cache[key]

    def _block_mask(self, like: torch.Tensor) -> torch.Tensor:
        """:attr:`_block` (a 0/1 mask) in the dtype of ``like`` (a no-op unless the
        module's and the parameters' dtypes differ)."""
        return self._block if self._block.dtype == like.dtype else self._block.to(like.dtype)

    def _self_proj(self) -> nn.Linear:
        return self.proj if self.variant == "no-het" else self.proj_self

    def _path_params(self) -> list[tuple[nn.Linear, _NodeAttention]]:
        if self.variant == "no-het":
            return [(self.proj, self.paths["all"])]
        return [(self.proj_uav, self.paths["uu"]), (self.proj_mt, self.paths["mu"])]

    def _row_width(self, k: int) -> int:
        """Width ``C`` of the neighbour rows for ``K`` slots: what the paths need,
        padded with zero columns so that a ``(H, K) x (K, C)`` product has at least
        400 multiply-adds (torch's CPU ``bmm`` runs smaller ones in a slow loop)."""
        return max(self._min_width, min(64, -(-400 // (self.heads * max(k, 1)))))

    # -- data layout ----------------------------------------------------------
    def pack(self, nb: Neighbourhood) -> PackedNeighbourhood:
        """The neighbour rows and masks of ``nb`` (see :class:`PackedNeighbourhood`)."""
        batch = tuple(nb.self_x.shape[:-2])
        t = nb.self_x.shape[-2]

        def flat(x: torch.Tensor, keep: int) -> torch.Tensor:
            return x.reshape(-1, *x.shape[x.ndim - keep :])

        if self.variant == "no-het":
            w, ew = self.node_width, self.edge_width
            self_x = self._pad(flat(nb.self_x, 2), w)
            x = torch.cat([self._pad(flat(nb.uav_x, 2), w), self._pad(flat(nb.mt_x, 2), w)], -2)
            e = torch.cat([self._pad(flat(nb.uav_e, 3), ew), self._pad(flat(nb.mt_e, 3), ew)], -2)
            mask = torch.cat([flat(nb.uav_mask, 2), flat(nb.mt_mask, 2)], dim=-1)
            paths = [(x, e, mask)]
        else:
            self_x = flat(nb.self_x, 2)
            paths = [
                (flat(nb.uav_x, 2), flat(nb.uav_e, 3), flat(nb.uav_mask, 2)),
                (flat(nb.mt_x, 2), flat(nb.mt_e, 3), flat(nb.mt_mask, 2)),
            ]
        b = self_x.shape[0]
        sizes = tuple(x.shape[-2] for x, _, _ in paths)
        k_max = max(sizes)
        c = self._row_width(k_max)
        # written in place (fewer large temporaries than concatenating and padding)
        u = self_x.new_zeros(len(paths), b, t, k_max, c)
        bias = self_x.new_full((len(paths), k_max + 1, b, t), float("-inf"))
        for p, (x, e, mask) in enumerate(paths):
            k, f, ew = x.shape[-2], x.shape[-1], e.shape[-1]
            u[p, :, :, :k, :f] = x.unsqueeze(1)  # shared by the T targets
            u[p, :, :, :k, f : f + ew] = e
            u[p, :, :, :k, f + ew] = 1.0
            bias[p, :k].masked_fill_(mask.permute(2, 0, 1), 0.0)
        bias[:, k_max] = 0.0  # the self-loop
        return PackedNeighbourhood(self_x, u, bias.unsqueeze(-1), batch, sizes)

    # -- parameters as row matrices -------------------------------------------
    def _row_matrices(self, c: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``M (P, H C, D)`` the messages of the neighbour rows per head (block
        diagonal: head ``h``'s rows ``h C .. h C + C`` map to its ``dh`` outputs),
        ``s (P, C, H)`` the rows' scores, and ``A (D, 2 P H)`` such that ``h_i A``
        holds every path's ``a^src · h_i`` then its self-loop score ``(a^src +
        a^dst) · h_i``.

        Built with few tensor operations (their count, not their size, is the cost):
        one concatenation of every path's rows ``R (P, C, D)``, one stack of every
        attention vector, and block-diagonal masks (``(H, 1, D)``, true where column
        ``d`` belongs to head ``h``) instead of products with an identity.
        """
        h, d = self.heads, self.dim
        pieces, vecs = [], []
        for (proj, att), (f, e) in zip(self._path_params(), self._widths, strict=True):
            pieces += [proj.weight.t(), att.edge.weight.t(), proj.bias.unsqueeze(0)]
            if c > f + e + 1:
                pieces.append(proj.weight.new_zeros(c - f - e - 1, d))
            vecs += [att.a_src, att.a_dst, att.a_edge]
        n_p = len(self._widths)
        r = torch.cat(pieces).view(n_p, 1, c, d)  # (P, 1, C, D)
        a_src, a_dst, a_edge = torch.stack(vecs).view(n_p, 3, 1, d).unbind(1)  # (P, 1, D)
        block = self._block_mask(r)  # (H, 1, D)
        # edge rows score with a^e, every other row (node features, bias) with a^dst
        a_row = torch.where(self._edge_rows(c, r.device), a_edge, a_dst)  # (P, C, D)
        s = (r.squeeze(1) * a_row).view(n_p, c, h, d // h).sum(-1)  # (P, C, H)
        m = (r * block).view(n_p, h * c, d)  # (P, H C, D)
        # A[(h', j), (k, p, h)] = [a^src, a^src + a^dst][k][p, h, j] if h == h'
        pair = torch.stack([a_src, a_src + a_dst]) * block.squeeze(1)  # (2, P, H, D)
        return m, s, pair.permute(3, 0, 1, 2).reshape(d, 2 * n_p * h)

    def _attend(
        self,
        pk: PackedNeighbourhood,
        h_self: torch.Tensor,
        s_row: torch.Tensor,
        a_src: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The node-level attention of every meta-path and head, from the target
        projections ``h_self (B, T, D)`` and the score matrices of
        :meth:`_row_matrices`: the weights ``alpha (P, K+1, B, T, H)`` (self-loop
        last), the weighted neighbour rows ``u_bar = Σ_j α_j u_j (P, B, T, H, C)``
        and the self-loop term ``α_self h_i (P, B, T, H, dh)``."""
        n_p, b, t, k, c = pk.u.shape
        h, dh = self.heads, self.dh
        # (2, P, 1, B, T, H): a^src · h_i and the self-loop's score
        s_tgt = (h_self @ a_src).unflatten(-1, (2, n_p, 1, h)).permute(2, 3, 4, 0, 1, 5)
        s_nb = torch.bmm(pk.u.view(n_p, -1, c), s_row).view(n_p, b, t, k, h)
        # slot-major (the concatenation writes it contiguous): the softmax over the
        # slots is then a reduction over an outer axis, several times faster on a CPU
        # than over an axis of 11 next to one of 4
        s_nb = s_nb.permute(0, 3, 1, 2, 4)
        s_src, s_self = s_tgt.unbind(0)  # unbind, not indexing: no zero-filled gradients
        scores = torch.cat([s_nb + s_src, s_self], dim=1)  # (P, K+1, B, T, H)
        # in place (neither the concatenation's backward nor the LeakyReLU's, which
        # reads its result, needs the overwritten values); the mask bias (0 or -inf)
        # goes first: LeakyReLU(s + b) = LeakyReLU(s) + b for b in {0, -inf}
        alpha = torch.softmax(F.leaky_relu_(scores.add_(pk.bias), 0.2), dim=1)
        # Σ_j α_j u_j per head, its per-path, per-head messages, and the self-loop
        a_nb, a_self = alpha.split([k, 1], dim=1)
        u_bar = torch.matmul(a_nb.permute(0, 2, 3, 4, 1), pk.u)  # (P, B, T, H, C)
        a_self = a_self.squeeze(1).unsqueeze(-1) * h_self.unflatten(-1, (h, dh))
        return alpha, u_bar, a_self

    def forward(
        self, nb: Neighbourhood | PackedNeighbourhood, return_attention: bool = False
    ) -> torch.Tensor | tuple[torch.Tensor, dict[str, Any]]:
        """Embeddings ``(..., T, dim)`` of the targets.

        ``nb`` may be packed already (:meth:`pack`). With ``return_attention``, also a
        dict: ``"node"`` maps each meta-path to its ``(..., T, K+1, H)`` node-level
        weights (self-loop last; for ``"no-het"`` one path ``"all"`` over the UAV then
        the MT neighbours) and ``"semantic"`` holds the ``(..., P)`` meta-path weights
        β (fixed 1/P for ``"no-fusion"``, a single 1 for ``"no-het"``).
        """
        pk = nb if isinstance(nb, PackedNeighbourhood) else self.pack(nb)
        n_p, b, t, k, c = pk.u.shape
        h, d = self.heads, self.dim
        m, s_row, a_src = self._row_matrices(c)
        h_self = self._self_proj()(pk.self_x)  # (B, T, D)
        alpha, u_bar, a_self = self._attend(pk, h_self, s_row, a_src)
        # without gradient the products and activations overwrite their inputs (the
        # same kernels, the same values; fewer fresh buffers to fill)
        inplace = not torch.is_grad_enabled()
        baddbmm = torch.Tensor.baddbmm_ if inplace else torch.baddbmm
        z = baddbmm(a_self.view(n_p, b * t, d), u_bar.view(n_p, b * t, h * c), m)
        z = F.elu(z, inplace=inplace).view(n_p, b, t, d)
        if self.variant == "full":
            w = (self.sem(z).tanh_() @ self.q).mean(-1)  # (P, B); tanh_ reads its result
            # written out: torch.softmax is slow on CPU for many rows of 2 entries
            ex = (w - w.detach().amax(0)).exp()
            beta = ex / ex.sum(0)
            if inplace:
                out = z.mul_(beta[:, :, None, None]).sum(0).add_(h_self)
            else:
                out = (beta[:, :, None, None] * z).sum(0) + h_self
        elif self.variant == "no-fusion":
            beta = torch.full((n_p, b), 1.0 / n_p, dtype=z.dtype, device=z.device)
            out = z.mean(0).add_(h_self) if inplace else z.mean(0) + h_self
        else:
            beta = torch.ones(1, b, dtype=z.dtype, device=z.device)
            out = z[0] + h_self
        out = out.reshape(*pk.batch, t, d)
        if not return_attention:
            return out
        names = ("all",) if self.variant == "no-het" else ("uu", "mu")
        node = {
            name: torch.cat([alpha[p, :kp], alpha[p, k:]])
            .permute(1, 2, 0, 3)
            .reshape(*pk.batch, t, kp + 1, h)
            for p, (name, kp) in enumerate(zip(names, pk.sizes, strict=True))
        }
        return out, {"node": node, "semantic": beta.t().reshape(*pk.batch, n_p)}
