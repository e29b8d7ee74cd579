"""Curriculum learning on Leo and MuJoCo robots (the thesis's Ch. 6): the study of Table 6.4
(:mod:`.study`), the RNN switching strategy's data set (:mod:`.dataset`) and the commands
(:mod:`.cli`)."""
