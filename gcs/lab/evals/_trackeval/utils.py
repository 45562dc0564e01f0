"""The parts of TrackEval 1.3.0's utils that CLEAR, Identity and HOTA use, verbatim."""

def init_config(config, default_config, name=None):
    """Initialise non-given config values with defaults"""
    if config is None:
        config = default_config
    else:
        for k in default_config.keys():
            if k not in config.keys():
                config[k] = default_config[k]
    if name and config['PRINT_CONFIG']:
        print('\n%s Config:' % name)
        for c in config.keys():
            print('%-20s : %-30s' % (c, config[c]))
    return config



class TrackEvalException(Exception):
    """Custom exception for catching expected errors."""
    ...
