#!/usr/bin/env python3
"""Dump a run's TensorBoard events as JSON, read by TensorBoard's own reader.

    python3 scripts/tb_events.py RUN/tb

Uses `tensorboard.backend.event_processing.event_accumulator` (what the
TensorBoard server loads event files with, so superseded steps of a
resumed run are purged exactly as the dashboard purges them) and prints
one JSON object: `scalars` (tag -> [[step, value], ...]), `text` (tag ->
[[step, markdown], ...]) and `hparams` (the hparams plugin's session-start
hyper-parameters, parsed with TensorBoard's own protos). Standard library
plus TensorBoard (installed by `cargo xtask setup` into the cache).
"""
import json
import sys

from tensorboard.backend.event_processing import event_accumulator as ea
from tensorboard.plugins.hparams import plugin_data_pb2


def main(path):
    acc = ea.EventAccumulator(
        path,
        size_guidance={ea.SCALARS: 0, ea.TENSORS: 0, ea.IMAGES: 0},
        purge_orphaned_data=True,
    )
    acc.Reload()
    tags = acc.Tags()
    out = {"scalars": {}, "text": {}, "hparams": {}, "metrics": [], "images": {}}
    for t in tags.get("scalars", []):
        out["scalars"][t] = [[e.step, e.value] for e in acc.Scalars(t)]
    for t in tags.get("tensors", []):
        for e in acc.Tensors(t):
            if e.tensor_proto.string_val:
                out["text"].setdefault(t, []).append(
                    [e.step, e.tensor_proto.string_val[0].decode()]
                )
    for t in tags.get("images", []):
        out["images"][t] = [[e.step, e.width, e.height] for e in acc.Images(t)]
    try:
        content = acc.PluginTagToContent("hparams")
    except KeyError:
        content = {}
    for tag, raw in content.items():
        data = plugin_data_pb2.HParamsPluginData.FromString(raw)
        if data.HasField("session_start_info"):
            for k, v in data.session_start_info.hparams.items():
                kind = v.WhichOneof("kind")
                out["hparams"][k] = getattr(v, kind)
        if data.HasField("experiment"):
            out["metrics"] = [m.name.tag for m in data.experiment.metric_infos]
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
