"""The study's edge, the top layer (it may import every other one): the command line
(`cli`), settings (`settings`, `schema`, `config`), tasks (`tasks`), runs and their
publication (`runner`, `publish`), stored trajectories (`trajectories`), report, figures
and progress (`report`, `plotting`, `newton_plots`, `progress`, `graphviz`, and
`animation_preview`), the Monte Carlo campaign (`campaign`, `campaign_runner`).
"""
