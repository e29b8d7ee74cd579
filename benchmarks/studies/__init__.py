"""The thesis's studies as benchmark suites, one folder each with its experiment code, its
commands and a README.md of its findings:

* ``swingup``: the cart-pendulum swing-up, OC and NMPC, and the break-even regret study (Ch. 3);
* ``squat``: Leo squatting with NMPC and the CAL / MPML compensators (Ch. 4);
* ``walking``: Leo walking with SARSA and the damage of exploration strategies (Ch. 2);
* ``diffmodel``: difference models across the reality gap (Ch. 5);
* ``curriculum``: curriculum learning on Leo and MuJoCo robots (Ch. 6).
"""
