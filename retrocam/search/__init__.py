"""Detection in regions of interest: predictions, crops, discovery scans, IR guiding colour.

``PairSearch`` (``guide.py``) is what ``PairProcessor`` calls under
``detection.search.mode: roi``; see docs/detection.md for the whole design.
"""

from .guide import PairSearch
from .options import SearchConfig
from .predict import Prediction, Predictor
from .stream import StreamCost

__all__ = ["PairSearch", "Prediction", "Predictor", "SearchConfig", "StreamCost"]
