"""Datasets and training for the learned parts: the diffusion planners and the offline detector.

    scenes.py            training_scene(seed): the houses and arenas behind planner dataset scene seeds
    topview_samples.py   top-view samples: top render, inflated occupancy, A* label paths
    fpv_samples.py       FPV samples: drone poses, visible floor goals, A* floor paths projected into the image
    planner_dataset.py   ``agentic-diffusion dataset build``: splits, .npz storage, loading (PlannerSplit)
    planner_train.py     the planners' loss and augmentation; ``train --planner``: the older epoch-based loop
    pipeline.py          ``agentic-diffusion train --config F``: data, training (one process or torchrun), resume,
                         EMA, weights + manifest; pipeline_config.py validates the configs in configs/
    detector_dataset.py  detector renders with box labels from the renderer's object ids
    detector_train.py    ``python -m training.detector_train``: the offline detector's training

Only the CLI (and the benchmarks, which may import anything) import this package; it imports the planners, the
detector's network, the simulator and the world model, never the other way round.
"""
