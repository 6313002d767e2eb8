"""``semnav evaluate``: generated scenes x controllers x noise presets, many episodes,
statistics and a report; episodes run in parallel on Dask (:mod:`.execute`).
"""
