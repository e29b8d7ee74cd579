"""Leo squatting with NMPC and the CAL / MPML compensators (the thesis's Ch. 4): squat episodes
(:mod:`.episode`), compensator training (:mod:`.rl`), the safety sweep of Fig. 4.4 (:mod:`.safety`),
Table 4.1 (:mod:`.table`), figures (:mod:`.figures`) and the commands (:mod:`.cli`)."""
