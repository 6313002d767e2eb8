"""The one error root of the cbf package."""


class CbfError(ValueError):
    """Bad input to the CBF core or the sampler; the message names the offending field."""
