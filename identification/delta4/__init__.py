"""The Delta 4 paper's procedure, a client of the core: its laser campaign (set-up file, campaign
files, protocols, simulator), the two stages, the Cramer-Rao bound, the planner, the viewer, the
report and the studies (:mod:`identification.delta4.studies`), and its commands."""
