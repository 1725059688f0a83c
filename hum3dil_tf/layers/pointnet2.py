"""PointNet++ encoder, single-scale grouping (Qi et al., NeurIPS 2017): a Table 3 backbone."""

import keras
import tensorflow as tf

from hum3dil_tf.keypoints import NUM_JOINTS
from hum3dil_tf.layers import point_ops
from hum3dil_tf.layers.pointnet import PointSetBackbone


@keras.saving.register_keras_serializable(package="hum3dil")
class PointNet2Encoder(PointSetBackbone):
    """Set-abstraction levels, a global set abstraction, then Dense -> one feature per joint.

    Call: `layer(tokens, points_xyz, mask)` with tokens [B, N, C], points_xyz [B, N, 3] (box
    frame, m) and mask [B, N] (1 real, 0 padding) -> joint features [B, num_joints, embed_dim].

    Each level picks num_centroids[l] centroids by farthest point sampling among the real points
    (from the first real point), groups the first num_samples[l] real points within radii_m[l]
    of each centroid, concatenates their offsets from the centroid (m) with their features, runs
    the shared Dense + ReLU layers mlp_widths[l] and max-pools each group. Centroids become the
    next level's points. With fewer real points than centroids, chosen points repeat (the max is
    unchanged). The global level runs global_mlp_widths on [xyz; features] of the last
    centroids and max-pools them. A pedestrian with no real point pools to zeros, so its joint
    features are the last Dense's bias. No batch normalisation (its statistics would see padding).

    HUM3DIL gives no sizes for this ablation; the defaults are Qi et al.'s SSG classification
    network, its radii read as metres (a pedestrian is about 1.8 m tall).
    """

    def __init__(self, embed_dim, num_joints=NUM_JOINTS, num_centroids=(512, 128),
                 radii_m=(0.2, 0.4), num_samples=(32, 64),
                 mlp_widths=((64, 64, 128), (128, 128, 256)), global_mlp_widths=(256, 512, 1024),
                 **kwargs):
        super().__init__(embed_dim, num_joints, **kwargs)
        self.num_centroids = tuple(num_centroids)
        self.radii_m = tuple(radii_m)
        self.num_samples = tuple(num_samples)
        self.mlp_widths = tuple(tuple(widths) for widths in mlp_widths)
        self.global_mlp_widths = tuple(global_mlp_widths)
        num_levels = len(self.num_centroids)
        for name in ("radii_m", "num_samples", "mlp_widths"):
            if len(getattr(self, name)) != num_levels:
                raise ValueError(f"{name}: expected one entry per level ({num_levels}, as "
                                 f"num_centroids), got {getattr(self, name)}")
        if not num_levels or not all(self.mlp_widths) or not self.global_mlp_widths:
            raise ValueError("num_centroids, every mlp_widths entry and global_mlp_widths: "
                             "expected at least one entry each")

    def build(self, tokens_shape, points_xyz_shape):
        self.check_shapes(tokens_shape, points_xyz_shape)
        batch, width = tokens_shape[0], tokens_shape[-1]
        self.level_mlps = []
        for level, (size, samples) in enumerate(zip(self.num_centroids, self.num_samples)):
            mlp, width = self.shared_mlp(
                self.mlp_widths[level], (batch, size, samples, 3 + width), f"sa{level}")
            self.level_mlps.append(mlp)
        self.global_mlp, width = self.shared_mlp(
            self.global_mlp_widths, (batch, self.num_centroids[-1], 3 + width), "global")
        self.build_joint_head(batch, width)

    def call(self, tokens, points_xyz, mask):
        if mask.shape.rank != 2:
            raise ValueError(f"mask: expected shape [B, N], got {mask.shape}")
        features = tokens
        for level, mlp in enumerate(self.level_mlps):
            centroids = point_ops.farthest_point_sample(
                points_xyz, mask, self.num_centroids[level])
            groups = point_ops.ball_query(
                points_xyz, mask, centroids, self.radii_m[level], self.num_samples[level])
            grouped = point_ops.group_points(points_xyz, features, centroids, groups)
            for dense in mlp:
                grouped = dense(grouped)
            features = tf.reduce_max(grouped, axis=2)  # [B, S, C']
            points_xyz = tf.gather(points_xyz, centroids, batch_dims=1)
            # Every centroid is a real point unless the set had none.
            has_points = tf.cast(tf.reduce_any(mask > 0, axis=-1, keepdims=True), mask.dtype)
            mask = tf.broadcast_to(has_points, tf.shape(centroids))
        features = tf.concat([tf.cast(points_xyz, features.dtype), features], axis=-1)
        for dense in self.global_mlp:
            features = dense(features)
        return self.joints(features, mask)

    def get_config(self):
        config = super().get_config()
        config.update(num_centroids=self.num_centroids, radii_m=self.radii_m,
                      num_samples=self.num_samples, mlp_widths=self.mlp_widths,
                      global_mlp_widths=self.global_mlp_widths)
        return config
