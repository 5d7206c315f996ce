"""From a networks or run file's metadata to physical predictions: the scalers stored with the
networks (``meta["data"]["x_scaler"|"y_scaler"]``, written by ``moth-ocp train``/``prune``)."""

from __future__ import annotations

from ..data import MinMaxScaler

__all__ = ["scalers_from_meta"]


def scalers_from_meta(data_meta: dict) -> tuple[MinMaxScaler, MinMaxScaler]:
    """(x_scaler, y_scaler) from the ``data`` entry of a networks file's metadata.

    Raises KeyError or TypeError when the metadata holds no scalers (callers name the file).
    """
    return MinMaxScaler.from_dict(data_meta["x_scaler"]), MinMaxScaler.from_dict(data_meta["y_scaler"])
