"""Detection metrics: nuScenes mAP/NDS (devkit-exact) and KITTI AP_R40/AP_R11, on the CPU.

``evaluate`` is the nuScenes-style entry point, ``weighted_mAP`` its mAP over many sample weightings
at once (the bootstrap); ``PRESETS`` holds the metric configs.
"""

from .nuscenes import PRESETS, DetectionConfig, evaluate, format_table, get_config, weighted_mAP

__all__ = ["PRESETS", "DetectionConfig", "evaluate", "format_table", "get_config", "weighted_mAP"]
