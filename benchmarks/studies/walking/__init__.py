"""Leo walking and the hardware damage of exploration strategies (the thesis's Ch. 2): the
study of Table 2.2 (:mod:`.study`) and its command ``ocrl explore`` (:mod:`.cli`)."""
