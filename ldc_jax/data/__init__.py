"""Datasets: synthetic night scenes, readers of published layouts, grain pipelines."""
