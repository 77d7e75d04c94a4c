"""Closed-loop evaluation: collector rollouts, success / NCS metrics, state studies, reports."""
