"""Domain decomposition: a Cartesian process grid over the spatial axes
(cartesian.py) and the exchange of width-1 halos of whole columns (halo.py).
Nothing here knows about grains: the same code moves any array whose
leading three axes are the local (z, y, x) block with halos."""
from .cartesian import AXIS_NAMES, CartesianDecomposition, DecompositionError, choose_grid
from .halo import exchange_axis, exchange_all

__all__ = ["AXIS_NAMES", "CartesianDecomposition", "DecompositionError", "choose_grid",
           "exchange_axis", "exchange_all"]
