"""Closed-loop runs and the paper's experiments: ``semnav run`` and ``semnav experiments``."""
