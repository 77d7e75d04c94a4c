- stage: train memory/recast
  seconds: 0.0
  status: skipped (finished at step 1500)
