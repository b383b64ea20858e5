"""``twingrasp campaign``: the grasp success rate over seeded random missions, judged against the simulator's truth.

``distribution.py`` draws the missions, ``runner.py`` runs one in-process on the services' pure cores,
``busrun.py`` runs one through the real bus, ``truth.py`` holds the ground truth and the oracle's feasibility,
``judge.py`` judges an execution at the true geometry, ``report.py`` writes the outputs, ``campaign.py`` runs
the whole campaign and ``cli.py`` declares its flags (importing nothing heavy).
"""
