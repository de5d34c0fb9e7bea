"""Machine information saved with every benchmark JSON (the latency gate compares like with like)."""

import platform


def pytest_benchmark_update_machine_info(config, machine_info):
    try:
        import torch

        machine_info["torch"] = torch.__version__
        machine_info["cuda"] = torch.version.cuda
        machine_info["gpu"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
        machine_info["torch_threads"] = torch.get_num_threads()
    except ImportError:
        machine_info["torch"] = None
    machine_info["platform"] = platform.platform()
