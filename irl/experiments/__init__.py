"""End-to-end reproductions of the paper's experiments (``python -m irl.experiments.derk``)."""
