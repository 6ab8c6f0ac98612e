"""`companion campaign CAMPAIGN.toml`: a Monte Carlo grid of seeded experiment runs.

``grid`` reads the campaign file and expands its grid into runs, ``executors`` opens the local
process pool or the Dask cluster, ``runner`` runs the unfinished runs into ``results.jsonl``,
``report`` (with ``plot``) writes the aggregate table, figure and summary, and ``cli`` is the
subcommand.
"""
