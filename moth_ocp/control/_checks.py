"""Validation of the controllers' settings (errors name the settings class and field); the
validators live with the others in ``moth_ocp._util``.
"""

from __future__ import annotations

from .._util import check_positive, check_range, check_vector

__all__ = ["check_positive", "check_vector", "check_range"]
