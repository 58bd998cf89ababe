"""Every step parameter lives in PipelineConfig (and so in the scene file), with the step's own default."""

import dataclasses
import inspect

from search3d_rec.geometry import fuse_tsdf
from search3d_rec.objects.geometric import geometric_objects
from search3d_rec.pipeline import PipelineConfig, geometric_params
from search3d_rec.segment_features.merging import merge_segments


def _defaults(fn) -> dict:
    return {k: p.default for k, p in inspect.signature(fn).parameters.items() if p.default is not p.empty}


def test_geometric_backend_parameters_are_config_fields_with_the_backends_defaults():
    params = geometric_params(PipelineConfig())
    backend = _defaults(geometric_objects)
    backend.pop("up")  # from the gravity estimate, not a setting
    backend.pop("plane_search")  # the gravity estimate's plane search, reused
    assert params == backend


def test_fusion_and_merging_parameters_match_their_steps():
    config = PipelineConfig()
    fusion = _defaults(fuse_tsdf)
    assert (config.tsdf_voxel, config.tsdf_sdf_trunc, config.tsdf_depth_max) == (
        fusion["voxel_size"], fusion["sdf_trunc"], fusion["depth_max"])
    merging = _defaults(merge_segments)
    assert (config.merge_distance, config.merge_feature_rule) == (merging["max_distance"], merging["feature_rule"])


def test_a_changed_geometric_parameter_reaches_the_backend_and_the_scene_parameters():
    config = dataclasses.replace(PipelineConfig(), geometric_min_vertices=50)
    assert geometric_params(config)["min_vertices"] == 50
    assert dataclasses.asdict(config)["geometric_min_vertices"] == 50  # what _method_params stores


def test_speed_only_settings_stay_out_of_the_method_parameters():
    from search3d_rec.pipeline import method_settings

    base = method_settings(PipelineConfig())
    assert "frame_cache_mb" not in base
    assert method_settings(dataclasses.replace(PipelineConfig(), frame_cache_mb=0)) == base
    assert method_settings(dataclasses.replace(PipelineConfig(), frame_step=3)) != base
