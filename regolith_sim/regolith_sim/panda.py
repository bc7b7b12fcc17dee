"""The Franka Emika Panda as this project uses it: constants and the arm-only URDF, defined in the
contract (regolith_contract.panda) and re-exported here for the simulator's modules."""

from regolith_contract.panda import (  # noqa: F401
                                     BASE_LINK,
                                     FLANGE_LINK,
                                     JOINT_NAMES,
                                     LINK_NAMES,
                                     Q_DEFAULT,
                                     Q_MAX,
                                     Q_MIN,
                                     QD_MAX,
                                     QDD_MAX,
                                     TAU_MAX,
                                     TAU_RATE_MAX,
                                     TCP_ACCELERATION_MAX,
                                     TCP_ANGULAR_ACCELERATION_MAX,
                                     TCP_ANGULAR_VELOCITY_MAX,
                                     TCP_VELOCITY_MAX,
                                     TOOL_POINT,
                                     arm_urdf,
                                     description_dir,
                                     normalize_joint_positions,
)
