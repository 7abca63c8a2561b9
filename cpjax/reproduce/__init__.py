"""Scripted reproductions of the paper's case studies."""
