"""The paper's sweep table
(:data:`topobench.harness.studies.sweeps.SWEEPS`): every key is a config key, every value valid."""


def test_every_sweep_names_a_real_config_key_and_valid_values():
    from topobench.harness.host.config import resolve
    from topobench.harness.studies.sweeps import SWEEPS

    for name, (key, values) in SWEEPS.items():
        section, _, field = key.partition(".")
        for v in values:
            core, _ = resolve({key: str(v)})
            assert core[section][field] == v, (name, key, v)
