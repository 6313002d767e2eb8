"""Constrained float types shared by the settings and scenario models (pydantic).

A value out of bounds is refused with pydantic's message, which names the field.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

Finite = Annotated[float, Field(allow_inf_nan=False)]
"""Any finite float (no NaN, no infinity)."""
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
"""A finite float >= 0."""
Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
"""A finite float > 0."""
GammaBar = Annotated[float, Field(gt=0.0, le=1.0)]
"""The DCBF decay gamma_bar in (0, 1] (the controller's, and what a run or an evaluation
gives it); smaller is more conservative."""
