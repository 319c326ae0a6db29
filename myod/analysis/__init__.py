"""Offline: the paper's analyses of a recording and the measures behind every claim."""
