"""The linear head mapping each joint feature to a 3D position."""

import keras


@keras.saving.register_keras_serializable(package="hum3dil")
class JointHead(keras.layers.Layer):
    """One Dense(3) shared by all joints (embed_dim * 3 + 3 parameters).

    Call: joint features [B, J, embed_dim] -> joints [B, J, 3] in the box frame (m).
    """

    def build(self, input_shape):
        self.dense = keras.layers.Dense(3, name="dense")
        self.dense.build(input_shape)

    def call(self, joint_features):
        return self.dense(joint_features)

    def compute_output_shape(self, input_shape):
        return (*input_shape[:-1], 3)
