"""The tiny options each example script runs with as a smoke test: by the test suite
(tests/test_example_scripts.py) and when the docs build executes the gallery
(WARPMPM_GALLERY_RUN=1). Every script of this folder has an entry, so a new one is run too."""

SMOKE_ARGS = {
    "bar3d.py": ["--tiny", "--no-progress", "--no-animation"],
    "cantilever.py": ["--tiny", "--no-progress", "--no-animation"],
    "cube.py": ["--tiny", "--no-progress", "--no-animation"],
    "cantilever_damped.py": ["--tiny", "--no-progress", "--no-animation"],
    "cantilever_neo_hookean.py": ["--ramp", "0.05", "--hold", "0.05"],
    "cantilever_convergence.py": ["--cells", "2", "--periods", "0.6"],
    "cube_conservation.py": ["--cells", "4", "--periods", "0.5"],
    "bar_vibration.py": ["--mode", "1", "--cells", "8", "--ppc", "1", "--periods", "0.5", "--scheme", "usf"],
    "single_point.py": ["--periods", "0.5", "--no-csv"],
    "paper_matrix.py": ["--scheme", "usf", "--periods", "0.5", "--no-csv", "--no-resolution"],
    "user_material.py": ["--periods", "1"],
    "column_collapse.py": ["--aspect", "0.5", "--cells", "3", "--ppc", "1"],
}


def gallery_argv(gallery_conf, script_vars):
    """sphinx-gallery's ``reset_argv``: the options a script is executed with in the docs build."""
    import os

    return [*SMOKE_ARGS.get(os.path.basename(script_vars["src_file"]), []), "--device", "cpu"]
