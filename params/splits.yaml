# Data splits for decoder training, tuning and reporting (read by fastmap_ros/splits.py; every tool
# that trains, tunes or evaluates the decoder takes its floors and houses from here).
# Gibson: the shipped tokenizer and transformer were trained on the other 22 floors; none of the three
# below was ever trained on. Forkland_0 is for tuning (checkpoint pick, offsets, design choices);
# Merom_0 and Onaga_0 are for reporting only.
gibson:
  maps: ../shared/data/gibson/train_maps.npz
  val: [Forkland_0]
  test: [Merom_0, Onaga_0]
  # Held out from the goal prior's training only (the tokenizer and transformer trained on it): a
  # second floor to choose priors and the goal pose's score on. Drawn with
  # numpy.random.default_rng(2026).choice(train floors).
  guidance_val: [Stockman_0]
# ProcTHOR: the houses' sorted keys, permuted with numpy.random.default_rng(seed); the first `val`
# of the permutation are validation, the next `test` are test, the rest train.
procthor:
  maps: ../shared/data/procthor/train_maps.npz
  seed: 15
  val: 40
  test: 40
