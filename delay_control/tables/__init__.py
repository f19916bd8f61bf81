"""The paper's Tables 1-3 offline: run (:mod:`.runs`), print (:mod:`.formats`), compare (:mod:`.shape`), tune."""
