"""Choosing a bundle by frame budget (`recsm-export --budget-ms MS`): the candidate graph sizes and K
(`candidates.py`), the step time each gives on this machine with the runner's own fitting of full-size frames
(`fit_timing.py`), the accuracy a user then gets at full size on generated dev clips (`fit_accuracy.py`), and the
choice with its record for the manifest (`choice.py`). benchmarks/frontier.py measures the same candidates the same way.
"""
