"""The conversion as an Apache Beam pipeline, for the full dataset (optional extra:
`pip install -e ".[beam]"`).

Units (v1 files, v2 segments) are spread over the workers and converted there with
`convert.unit_outcomes`; the examples of each split are written by WriteToTFRecord as
DIR/SPLIT/SPLIT-SSSSS-of-NNNNN.tfrecord, what became of every label is counted in Beam metrics
(namespace "hum3dil_wod"), and DIR/dataset.json is written from them once the pipeline is done.
The same pipeline runs on DirectRunner, Dataflow, Flink or Spark: runner options (--project,
--region, --temp_location, ...) are passed through to PipelineOptions. Remote workers need
this package: build a wheel (`pip wheel --no-deps . -w dist`) and pass
`--extra_package dist/hum3dil_tf-*.whl`.
"""

import logging
import os

import apache_beam as beam
from apache_beam.metrics import Metrics, MetricsFilter
from apache_beam.options.pipeline_options import PipelineOptions

from hum3dil_tf.data import schema
from hum3dil_tf.data.wod import convert

NAMESPACE = "hum3dil_wod"


class ConvertUnit(beam.DoFn):
    """Unit -> serialized examples, tagged with their split; counts every outcome."""

    def __init__(self, options):
        super().__init__()
        self.options = options

    def process(self, unit):
        for outcome in convert.unit_outcomes(unit, self.options):
            Metrics.counter(NAMESPACE, convert.Summary.key(outcome)).inc()
            if outcome.status == "kept":
                yield beam.pvalue.TaggedOutput(outcome.split, outcome.example)
            elif outcome.status == "corrupt":
                logging.warning("corrupt: %s", outcome.where)


def _summary(result):
    counters = result.metrics().query(MetricsFilter().with_namespace(NAMESPACE))["counters"]
    counts = {}
    for counter in counters:
        value = counter.committed if counter.committed is not None else counter.attempted
        counts[counter.key.metric.name] = counts.get(counter.key.metric.name, 0) + value
    return convert.Summary(counts)


def write_beam(data_format, inputs, output_dir, options, pipeline_args, wod_split=None):
    """Converts inputs into output_dir with a Beam pipeline; returns the Summary."""
    units = convert.list_units(data_format, inputs, wod_split)
    convert.check_output(output_dir)
    pipeline = beam.Pipeline(options=PipelineOptions(pipeline_args))
    outputs = (pipeline
               | "Units" >> beam.Create(units)
               | "Spread" >> beam.Reshuffle()
               | "Convert" >> beam.ParDo(ConvertUnit(options)).with_outputs(*schema.SPLITS))
    for split in schema.SPLITS:
        _ = outputs[split] | f"Write {split}" >> beam.io.WriteToTFRecord(
            os.path.join(output_dir, split, split), file_name_suffix=".tfrecord")
    result = pipeline.run()
    result.wait_until_finish()
    summary = _summary(result)
    schema.write_dataset_info(
        output_dir, convert.dataset_info(data_format, inputs, summary, options))
    return summary
