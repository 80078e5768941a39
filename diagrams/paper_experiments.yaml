# The paper's simulated experiments ("Constrained Closed Loop Inverse Kinematics",
# sections IV and V), one named scenario each:
#
#   <Clip><number of task descriptors><Method>
#
#   Clip    Dance:  CMU 05_02, modern dance with expressive arms and a full-body 360 deg
#                   pirouette (section IV, Figs 3-7);
#           Boxing: CMU 02_05, punches and strikes with many hand-torso and hand-hand
#                   self-collisions (section V, Figs 10-11).
#   Tasks   8: waist, neck, shoulders, elbows, wrists (24 rows for 14 DOF,
#              over-constrained); 4: waist, neck, wrists (12 rows, 2 DOF of redundancy).
#   Method  Clik (eq 7, W = I, no constraints: the "without collision avoidance"
#           baseline), Weighting (W of eqs 10-23 in eq 8), GradientProjection (null-space
#           descent of the collision potential, the section III baseline), VirtualSurface
#           (eq 24 with d_c = 5 cm), Hybrid (weighted J* in eq 24 with d_c = 2.5 cm).
#
# Run one with `cclik-drake scenario run diagrams/paper_experiments.yaml --name
# Boxing4Hybrid --out RUN.npz`; list them with `cclik-drake scenario list FILE`. The
# clips are read from the shared motions folder ($CCLIK_MOTIONS_DIR, default
# ../shared/motions), never copied into the repository. The whole (low-pass filtered,
# scaled) clip is played at the default 200 Hz controller rate, kinematically (no servo
# plant), as in the paper's simulations.
#
# The first scenario of each clip carries an anchor (&dance, &boxing) that the others
# merge with `<<:`. A YAML merge is shallow, so every scenario restates its whole `clik`
# block; the method parameters the paper states (collision potential rho = 1,
# alpha = 50, beta = 2 "in all simulations"; d_c = 5 cm for the virtual surface and
# 2.5 cm in the hybrid) are the anchor &paper_method, merged into each `method`.
# All 20 share one diagram structure, rendered once: diagrams/paper_experiments__Dance8Clik.svg.

# Dance, 8 descriptors, plain CLIK: the unconstrained reference run of Figs 3 (top row)
# and 4-7, where the left hand penetrates the torso.
Dance8Clik: &dance
  motion: "motions:cmu/05_02_dance_expressive_arms_pirouette.bvh"
  clik:
    num_tasks: 8
    method: &paper_method
      name: clik
      weighting: {rho: 1.0, alpha: 50.0, beta: 2.0}
      gradient_projection: {rho: 1.0, alpha: 50.0, beta: 2.0}
      virtual_surface: {critical_distance: 0.05}
      hybrid_critical_distance: 0.025

# Dance, 8 descriptors, weighting matrix (eqs 10-23): the paper's proposed method.
Dance8Weighting:
  <<: *dance
  clik:
    num_tasks: 8
    method: {<<: *paper_method, name: weighting}

# Dance, 8 descriptors, gradient projection baseline (null-space collision descent).
Dance8GradientProjection:
  <<: *dance
  clik:
    num_tasks: 8
    method: {<<: *paper_method, name: gradient_projection}

# Dance, 8 descriptors, virtual surface alone (eq 24, d_c = 5 cm, W = I).
Dance8VirtualSurface:
  <<: *dance
  clik:
    num_tasks: 8
    method: {<<: *paper_method, name: virtual_surface}

# Dance, 8 descriptors, hybrid: weighting plus the virtual surface at d_c = 2.5 cm.
Dance8Hybrid:
  <<: *dance
  clik:
    num_tasks: 8
    method: {<<: *paper_method, name: hybrid}

# Dance, 4 descriptors, plain CLIK: section IV's own setting (4 task descriptors),
# without collision avoidance.
Dance4Clik:
  <<: *dance
  clik:
    num_tasks: 4
    method: {<<: *paper_method, name: clik}

# Dance, 4 descriptors, weighting: section IV's "with collision avoidance" run (Fig 3
# bottom row, Figs 4-7).
Dance4Weighting:
  <<: *dance
  clik:
    num_tasks: 4
    method: {<<: *paper_method, name: weighting}

# Dance, 4 descriptors, gradient projection baseline.
Dance4GradientProjection:
  <<: *dance
  clik:
    num_tasks: 4
    method: {<<: *paper_method, name: gradient_projection}

# Dance, 4 descriptors, virtual surface alone (d_c = 5 cm).
Dance4VirtualSurface:
  <<: *dance
  clik:
    num_tasks: 4
    method: {<<: *paper_method, name: virtual_surface}

# Dance, 4 descriptors, hybrid (d_c = 2.5 cm).
Dance4Hybrid:
  <<: *dance
  clik:
    num_tasks: 4
    method: {<<: *paper_method, name: hybrid}

# Boxing, 8 descriptors, plain CLIK: the self-colliding reference motion of section V.
Boxing8Clik: &boxing
  motion: "motions:cmu/02_05_punch_strike.bvh"
  clik:
    num_tasks: 8
    method: {<<: *paper_method, name: clik}

# Boxing, 8 descriptors, weighting: a bar of Fig 10 (over-constrained case).
Boxing8Weighting:
  <<: *boxing
  clik:
    num_tasks: 8
    method: {<<: *paper_method, name: weighting}

# Boxing, 8 descriptors, gradient projection baseline (not in Fig 10; for comparison).
Boxing8GradientProjection:
  <<: *boxing
  clik:
    num_tasks: 8
    method: {<<: *paper_method, name: gradient_projection}

# Boxing, 8 descriptors, virtual surface (d_c = 5 cm): a bar of Fig 10.
Boxing8VirtualSurface:
  <<: *boxing
  clik:
    num_tasks: 8
    method: {<<: *paper_method, name: virtual_surface}

# Boxing, 8 descriptors, hybrid (d_c = 2.5 cm): a bar of Fig 10.
Boxing8Hybrid:
  <<: *boxing
  clik:
    num_tasks: 8
    method: {<<: *paper_method, name: hybrid}

# Boxing, 4 descriptors, plain CLIK: the under-constrained reference run.
Boxing4Clik:
  <<: *boxing
  clik:
    num_tasks: 4
    method: {<<: *paper_method, name: clik}

# Boxing, 4 descriptors, weighting: a bar of Fig 11 (under-constrained case).
Boxing4Weighting:
  <<: *boxing
  clik:
    num_tasks: 4
    method: {<<: *paper_method, name: weighting}

# Boxing, 4 descriptors, gradient projection baseline (not in Fig 11; for comparison).
Boxing4GradientProjection:
  <<: *boxing
  clik:
    num_tasks: 4
    method: {<<: *paper_method, name: gradient_projection}

# Boxing, 4 descriptors, virtual surface (d_c = 5 cm): a bar of Fig 11, where redirection
# costs the most tracking accuracy.
Boxing4VirtualSurface:
  <<: *boxing
  clik:
    num_tasks: 4
    method: {<<: *paper_method, name: virtual_surface}

# Boxing, 4 descriptors, hybrid (d_c = 2.5 cm): a bar of Fig 11, as accurate as the
# weighting with the virtual surface as a second layer of protection.
Boxing4Hybrid:
  <<: *boxing
  clik:
    num_tasks: 4
    method: {<<: *paper_method, name: hybrid}
