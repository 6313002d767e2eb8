"""``semnav evaluate``: many seeded episodes on generated scenes, with statistics.

Generated scenes x controllers x noise presets, many episodes, statistics and a report;
episodes run in parallel on Dask (:mod:`.execute`).
"""
