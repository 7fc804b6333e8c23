"""The study's edge: the command line (`cli`), the settings (`settings`: one frozen
dataclass per table of the configuration; `config` and `default_study.toml`), the
tasks (`tasks`), the run of several tasks and its publication (`runner`, `publish`),
the stored trajectories (`trajectories`), the report, figures and progress (`report`,
`plotting`, `newton_plots`, `progress`, `graphviz`), and the Monte Carlo campaign's
draws and runner (`campaign`, `campaign_runner`).

The top layer: it may import every other one.
"""
