"""The training process that tests/test_faults.py kills, started from a fork server that has
imported TensorFlow and the package once (a fresh interpreter per kill spent most of the
test's time importing them)."""

import os
import resource
import signal

import train_process


def train_until_killed(target, when, data, run, resume, limit_bytes, train_fields, log_path):
    """Trains (or resumes) run in this process with the tiny config, and kills the process
    (SIGKILL) at the first publication of the file named target: just before its rename
    (when "before", the temporary truncated to half, as by a kill mid-write) or just after
    it. limit_bytes > 0: a file size limit (as `ulimit -f`). Steps run eagerly; stdout and
    stderr go to log_path."""
    train_process.log_to(log_path)
    if limit_bytes:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes,) * 2)
    replace = os.replace

    def killing_replace(src, dst, *args, **kwargs):
        if os.path.basename(dst) == target:
            if when == "before":
                os.truncate(src, os.path.getsize(src) // 2)
            else:
                replace(src, dst, *args, **kwargs)
            os.kill(os.getpid(), signal.SIGKILL)
        return replace(src, dst, *args, **kwargs)

    os.replace = killing_replace
    import tensorflow as tf

    from conftest import tiny_model_config
    from hum3dil_tf import training
    from hum3dil_tf.config import TrainConfig

    tf.config.run_functions_eagerly(True)
    training.train(tiny_model_config(), TrainConfig(**train_fields), data, run, resume=resume,
                   verbose=0)
