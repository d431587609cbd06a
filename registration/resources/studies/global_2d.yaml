# Global alignment in 2D: ACES loop closures and relations from a guess off by up to 2 m, any heading.
# Run: registration study global_2d [--limit 2]   (CI: a reduced run; scripts/run_studies.py: full)
name: global_2d
kind: pairs
description: >
  The ACES relations (Kümmerle et al. 2009) as loop closures and relocalisation: every relation with
  t2 - t1 > 5 s from odometry (the loop closures), and the relations with t2 - t1 <= 5 s from
  odometry composed with a random offset up to 2 m and any heading. Ours: the correlative
  branch-and-bound search over ±3 m / ±180 deg about the guess, refined by our ICP and verified;
  on the loop closures also the search over the whole scene (init: global); and our ICP alone from
  the guess, to show its basin. Right within 0.1 m / 1 deg.
seed: 2016
samples: 2
threads: 1
success: {t_ok: 0.1, r_ok: 1.0}
levels:
  odometry: {translation: 0.0, rotation_deg: 0.0, samples: 1}

datasets:
  - name: aces-loops
    kind: relations
    log: ../data/carmen-2d/aces.clf.bz2
    relations: ../data/carmen-2d/aces.relations
    min_dt: 5.0
    max_dt: 100000.0
    max_range: 50.0
    init: odometry
    levels:
      odometry: {translation: 0.0, rotation_deg: 0.0, samples: 1}
    diagnostics: {config: scan2d_robust}
  - name: aces-offset
    kind: relations
    log: ../data/carmen-2d/aces.clf.bz2
    relations: ../data/carmen-2d/aces.relations
    max_dt: 5.0
    max_range: 50.0
    every: 4
    init: odometry
    levels:
      offset-2m-any: {translation: 2.0, rotation_deg: 180.0, spread: uniform}
    diagnostics: {config: scan2d_robust}

methods:
  - {name: ours-correlative, config: scan2d_robust, search: [3.0, 180.0]}
  # loop closures: odometry drifts by up to ~19 m / 46 deg over these intervals, beyond any small window
  - {name: ours-correlative-global, config: scan2d_robust, init: global, datasets: [aces-loops]}
  - {name: ours-local, config: scan2d_robust}
