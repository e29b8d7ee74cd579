"""Difference models across the reality gap (the thesis's Ch. 5): the comparison of Tables 5.2
and 5.3 (:mod:`.study`) and its command ``ocrl diffmodel`` (:mod:`.cli`)."""
