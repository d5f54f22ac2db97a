"""Evaluation of tactile generators (paper section IV): metrics, bootstrap, tables, figures, report."""

__all__ = ["evaluate_runs"]


def __getattr__(name: str) -> object:
    if name == "evaluate_runs":  # lazy: importing the package must not import torch
        from sovkit.vtsyn.eval.evaluate import evaluate_runs

        return evaluate_runs
    raise AttributeError(name)
