"""Per-vertex transfer, the precomputed data: ``T[v, texel] = V(x_v, w) max(0, n_v . w) / pi`` in the
Haar basis, sparsified.

:class:`~prt.transfer.matrix.Transfer` is the data (CSR rows in float32 or the compact float16 format of
:mod:`~prt.transfer.compact`; its stored bytes are the paper's data size);
:func:`~prt.transfer.precompute.compute_transfer` computes it; :mod:`~prt.transfer.context` holds what a
precompute needs besides the vertices (:class:`~prt.transfer.context.PrecomputeContext`, and the
occluders' caster, :func:`~prt.transfer.context.occluders`); :class:`~prt.transfer.blocks.TileLayout` (the
relight's, with :class:`~prt.transfer.layout.ColumnLayout` the bench's baseline) and
:class:`~prt.transfer.store.RowStore` (float32) / :class:`~prt.transfer.compact.CompactRowStore` (float16)
are its layouts for relighting and for growing refinements."""
from prt.transfer.blocks import TileLayout, spatial_order
from prt.transfer.context import PrecomputeContext, can_occlude, occluders, ray_offset, scene_caster
from prt.transfer.layout import ColumnLayout
from prt.transfer.matrix import DEFAULT_REL_THRESHOLD, Transfer, sparsify
from prt.transfer.precompute import compute_transfer, dense_transfer, warmup
from prt.transfer.store import CSRView, RowStore

__all__ = ["PrecomputeContext", "can_occlude", "occluders", "scene_caster", "ColumnLayout", "TileLayout", "spatial_order", "DEFAULT_REL_THRESHOLD",
           "Transfer", "sparsify", "compute_transfer", "dense_transfer", "ray_offset", "warmup", "CSRView",
           "RowStore"]
