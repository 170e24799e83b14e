"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
# The suite runs what a library user gets: ``import jaxplan`` sets no XLA flags (jaxplan/_xla.py), so XLA:CPU runs
# the walk's loop op by op. The ``jaxplan`` commands the tests start as subprocesses would set the one-kernel
# option (a single walk compiled into one kernel takes ~1.5x longer to compile and is another compiled shape than
# the suite's in the shared compile cache, BENCHMARKS.md issue 17): they inherit JAXPLAN_XLA_FLAGS=off, so they
# find the suite's kernels. tests/test_planner.py::test_one_kernel_walk runs a process with the option on and
# compares its paths with this process's.
os.environ.setdefault("JAXPLAN_XLA_FLAGS", "off")

# JAXPLAN_COMPILE_LOG=DIR: record every trace, lowering and XLA compile per test (tests/compile_log.py; off by
# default). The jaxplan subprocesses of the tests record theirs too (tests/compile_log_site on their PYTHONPATH).
if os.environ.get("JAXPLAN_COMPILE_LOG"):
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import compile_log

    compile_log.install()
    _site = str(Path(__file__).resolve().parent / "compile_log_site")
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (_site, os.environ.get("PYTHONPATH")) if p)
else:
    compile_log = None


def pytest_configure(config):
    """The tests share compiled kernels through the persistent compile cache, as the ``jaxplan`` command does.

    Without it only tests that go through ``jaxplan.cli.main.main`` turned the cache on (in their own process),
    and each pytest-xdist worker compiled every kernel shape it met itself: most of the suite's time in CI,
    where the cache (``$JAXPLAN_CACHE_DIR``, ``.ci/run``: ``.jax-cache`` in the checkout) starts empty.
    A cache hit returns the same executable, so no result depends on it.
    """
    from jaxplan.aot import enable_compile_cache

    enable_compile_cache()
    # pytest-xdist's --dist loadfile hands out whole files, by default the files with the most tests first: the
    # slowest files (few, long tests: test_golden.py has one) then started last and one worker ran them alone at
    # the end. The files keep the order pytest_collection_modifyitems gives them (SLOWEST_FIRST).
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


#: The slowest test files, slowest first (worker seconds per file in stop 44's cold record of `make test`,
#: `JAXPLAN_COMPILE_LOG`, less what stop 45's helpers measured they saved: BENCHMARKS.md); the others follow in
#: pytest's order. xdist's loadfile hands each worker its next file when the one it runs is nearly done, so starting
#: the long files first lets the two workers end together. test_diff.py runs before test_al.py (the AL tests reuse
#: its compiled walks through the compile cache), test_wound.py before test_golden.py (the golden murine plan then
#: finds its kernels compiled: the same model, tests/golden/record.py MURINE).
SLOWEST_FIRST = ("test_diff.py", "test_walk.py", "test_robot_collision.py", "test_diff_golden.py", "test_al.py",
                 "test_layers.py", "test_planner.py", "test_wound.py", "test_wound_scans.py", "test_robot.py",
                 "test_tune.py", "test_layers_replan.py", "test_experiments.py", "test_robustness.py",
                 "test_robot_timing.py", "test_robot_cli.py", "test_reference.py", "test_cli_map.py",
                 "test_constraints.py", "test_layers_models.py", "test_golden.py", "test_toolpath.py")


#: The slow tier: tests marked ``slow`` (pyproject.toml's marker), left out by ``pytest -m "not slow"``
#: (``make test-fast``, the fast tier, meant to run in under 3 minutes on the 2-core CPU with a warm compile cache;
#: every test file but test_wound_scans.py and test_diff_golden.py keeps tests there, so each module is still
#: exercised). ``file: tests`` (every parametrization of each). Slow: a test (with its module fixture) that took
#: more than ~5 s in a ``--durations=0`` run of the fast tier or of its file (2026-12-20, the 2-core AMD VM), mostly
#: compiling a walk or planning a whole wound. Marked here rather than in the files: one table, measured in one run.
SLOW = {
    "test_al.py": ("test_same_step_objective_as_the_exact_solver", "test_keep_out_disc_on_the_semi_ellipsoid",
                   "test_al_solves_the_geodesic_step_like_the_multisection",
                   "test_al_gradient_is_implicit_through_the_heading_with_a_keep_out"),
    "test_constraints.py": ("test_cli_keep_out_polyline_keeps_its_clearance",),
    "test_cli_fill.py": ("test_fill_layers_1_writes_the_alias_s_paths",),
    "test_diff.py": ("test_equals_the_planner_where_stp_divides_every_leg",
                     "test_gradient_matches_central_differences", "test_gradient_in_the_pattern_offset",
                     "test_continuous_in_stp_where_the_planner_jumps", "test_gradient_in_the_cloud_points",
                     "test_vmap_over_stp",
                     "test_geodesic_equals_the_planner_and_its_gradient_matches_central_differences"),
    "test_diff_golden.py": ("test_same_j_as_map_path_on_the_golden_cloud",),
    "test_experiments.py": ("test_rows_resume_and_the_table", "test_a_failing_case_is_recorded_and_the_run_goes_on",
                            "test_ctrl_c_leaves_only_complete_rows_and_the_run_resumes",
                            "test_ray_rows_equal_the_serial_rows",
                            "test_tune_kind_row_meets_the_sweep_criterion_and_reports_eq5"),
    "test_golden.py": ("test_demo_mapping_and_murine_fill_unchanged",),
    "test_layers.py": ("test_cylinder_hole_three_layers", "test_murine_fill_outputs",
                       "test_murine_predicted_repair_targets",
                       "test_murine_multilayer_csv_through_robot_check_and_export", "test_murine_gcode_tool_changes",
                       "test_alternate_rotates_the_raster_between_layers", "test_same_plan_in_another_process",
                       "test_overhanging_wall", "test_wounds_found_by_depth",
                       "test_layer_height_deeper_than_the_wound"),
    "test_layers_replan.py": ("test_closed_loop_on_the_forearm", "test_parabolic_closed_loop_on_murine_wound_1"),
    "test_layers_models.py": ("test_murine_wound_meets_the_target_planned_for_its_bead_model",),
    "test_planner.py": ("test_sphere_passes_converge_like_geodesics",
                        "test_batch_matches_single_and_does_not_recompile",
                        "test_float64_walk_is_the_same_alone_and_in_a_batch",
                        "test_packed_roi_candidates_give_the_walk_of_all_gathered_slots",
                        "test_one_kernel_walk_is_the_op_by_op_walk", "test_real_scan_maps_in_scanner_coordinates"),
    "test_reference.py": ("test_sphere_objective_agrees", "test_plane_waypoints_agree"),
    "test_robot.py": ("test_placement_optimiser_makes_path_reachable",
                      "test_margin_gradient_matches_finite_differences"),
    "test_robot_cli.py": ("test_place_cli", "test_check_unreachable_exit_3"),
    "test_robot_timing.py": ("test_export_of_a_noisy_cylinder_has_no_jump", "test_time_optimal_keeps_every_joint_limit",
                             "test_report_json_has_the_time_optimal_timing", "test_gcode_feed_respects_the_joint_limits",
                             "test_gcode_feed_lowered_where_the_acceleration_binds",
                             "test_refusal_judges_the_program_as_written",
                             "test_a_fast_continuous_motion_is_refined_until_it_keeps_the_bound",
                             "test_a_continuation_keeps_the_strokes_that_kept_the_bound",
                             "test_a_travel_move_too_fast_for_the_joints_gets_its_own_feed"),
    "test_robot_collision.py": ("test_a_tall_obstacle_beside_the_forearm_names_the_link",
                                "test_a_wall_the_cone_cannot_clear_is_cleared_beyond_it_and_exported",
                                "test_second_layer_over_the_first_and_a_planted_bead",
                                "test_a_post_between_two_strokes_is_hit_by_the_travel_move",
                                "test_the_tip_rides_at_the_top_of_its_bead_and_over_a_ring_closing_on_itself",
                                "test_the_stand_off_follows_the_plans_bead_model",
                                "test_a_travel_move_out_of_reach_at_its_lift_is_lifted_less",
                                "test_a_posture_change_between_strokes_is_a_checked_timed_joint_space_move",
                                "test_a_travel_move_off_a_joint_at_its_limit_is_reached_by_the_arms_self_motion",
                                "test_a_travel_move_over_a_fold_whose_walls_face_apart_goes_through_a_via_pose",
                                "test_a_travel_move_no_via_pose_clears_is_planned_in_the_joints"),
    "test_robustness.py": ("test_interrupt_during_planning_exits_130_and_writes_nothing",
                           "test_interrupt_during_writing_keeps_the_previous_complete_set",
                           "test_output_set_moves_all_or_nothing", "test_outputs_get_the_process_umask",
                           "test_cloud_in_metres_direction_along_the_normal_and_sparse_cloud_are_explained"),
    "test_toolpath.py": ("test_mapping_path_converts_segments_to_strokes", "test_real_scan_wound_to_gcode"),
    "test_tune.py": ("test_tuned_stp_is_within_one_percent_of_a_dense_sweep",
                     "test_two_basins_beat_refining_the_brackets_best_alone",
                     "test_default_weight_puts_the_optimum_near_eq5_on_the_semi_ellipsoid",
                     "test_a_failed_evaluation_is_written_as_json"),
    "test_walk.py": ("test_sphere_at_20_points_per_mm2_is_one_exact_segment",
                     "test_laid_out_gather_is_the_searched_gather",
                     "test_geodesic_runs_follow_the_exact_geodesic_polygon",
                     "test_geodesic_error_is_second_order_in_the_step",
                     "test_geodesic_is_differentiable_like_conformal",
                     "test_cli_reports_a_hole_in_the_json_and_the_summary",
                     "test_a_real_hole_still_splits_and_is_reported_with_its_cause",
                     "test_check_density_states_what_the_walk_needs",
                     "test_paper_roi_is_kept_where_it_holds_enough_points", "test_leaving_the_cloud_is_an_edge_gap",
                     "test_cli_geodesic_method_warning_and_gap_causes"),
    "test_wound.py": ("test_murine_waypoints_inside_indented_outline_and_on_surface",
                      "test_murine_conformal_fill_beats_projected_zigzag", "test_batch_equals_one_by_one",
                      "test_fill_stages_for_all_wounds_are_each_wounds_alone",
                      "test_curved_wound_coverage_meets_the_target",
                      "test_step_rows_run_in_chunks_each_row_its_own_step",
                      "test_short_point_space_on_a_noisy_cloud_uses_the_adaptive_roi",
                      "test_flat_disc_pass_spacing_equals_line_space", "test_flat_disc_coverage_matches_analytic",
                      "test_coverage_map_matches_the_metrics", "test_every_waypoint_has_a_unit_normal"),
    "test_wound_scans.py": ("test_one_path_per_wound", "test_level_pieces_no_pass_reached_get_passes"),
}


def pytest_collection_modifyitems(config, items):
    """Mark the :data:`SLOW` tests ``slow``; order the test files by :data:`SLOWEST_FIRST` (stable: within a file,
    and among the rest, pytest's order)."""
    for item in items:
        if item.originalname in SLOW.get(item.path.name, ()):
            item.add_marker(pytest.mark.slow)
    rank = {name: i for i, name in enumerate(SLOWEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))

def _logged(phase):
    """A hook wrapper recording the compiles of one test phase (``JAXPLAN_COMPILE_LOG``; nothing when it is off)."""

    @pytest.hookimpl(hookwrapper=True)
    def hook(item):
        if compile_log is not None:
            compile_log.start_test(item.nodeid, phase)
        yield
        if compile_log is not None:
            compile_log.end_test()

    return hook


pytest_runtest_setup = _logged("setup")
pytest_runtest_call = _logged("call")
pytest_runtest_teardown = _logged("teardown")


def pytest_sessionfinish(session):
    if compile_log is not None:
        compile_log.write()


@pytest.fixture
def real_scan_path():
    """``real_scan_path(name)`` -> path of a real scan, or skip when ../shared/data is absent. The real scans live
    beside the checkout (../shared/data/wounds, or $JAXPLAN_WOUND_DATA; never copied into the repo): the folder
    is the one the ``wound`` experiments look scan names up in (jaxplan.experiments.kinds.wound.data_dir)."""
    from jaxplan.experiments.kinds.wound import data_dir

    DATA = data_dir()

    def get(name: str) -> str:
        path = DATA / name
        if not path.exists():
            pytest.skip(f"real scan {name} not found under {DATA} (../shared/data is absent)")
        return str(path)

    return get
