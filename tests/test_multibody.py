"""The model's proof of correctness: Drake's MultibodyPlant of the generated URDF
agrees with the hand-written equations for every parameter set."""

import numpy as np
import pytest
from helpers import (
    build_multibody_plant,
    coriolis_vector,
    friction_matrix,
    gravity_vector,
    mass_matrix,
)

from flexarm_drake.model.dynamics import continuous_dynamics
from flexarm_drake.model.multibody import arm_urdf
from flexarm_drake.model.params import ArmParameters


@pytest.mark.parametrize("n", [1, 2, 3])
def test_multibody_plant_matches_hand_written_model(n):
    params = ArmParameters.from_set(n)
    plant = build_multibody_plant(params)
    context = plant.CreateDefaultContext()
    assert plant.num_positions() == 2 and plant.num_velocities() == 2
    assert plant.num_actuators() == 1
    rng = np.random.default_rng(10 + n)
    for _ in range(200):
        theta = rng.uniform(-2 * np.pi, 2 * np.pi, 2)
        theta_dot = rng.uniform(-5.0, 5.0, 2)
        u = rng.uniform(-50.0, 50.0, 1)
        plant.SetPositionsAndVelocities(context, np.concatenate([theta, theta_dot]))
        plant.get_actuation_input_port().FixValue(context, u)
        np.testing.assert_allclose(
            plant.CalcMassMatrix(context), mass_matrix(theta, params), rtol=0, atol=1e-9
        )
        np.testing.assert_allclose(
            plant.CalcBiasTerm(context),
            coriolis_vector(theta, theta_dot, params),
            rtol=0,
            atol=1e-9,
        )
        np.testing.assert_allclose(
            -plant.CalcGravityGeneralizedForces(context),
            gravity_vector(theta, params),
            rtol=0,
            atol=1e-9,
        )
        # Joint damping is not in the bias term but is in the forward dynamics.
        damping = np.array(
            [
                j.default_damping()
                for j in (plant.GetJointByName("joint1"), plant.GetJointByName("joint2"))
            ]
        )
        np.testing.assert_array_equal(np.diag(damping), friction_matrix(params))
        xdot = plant.EvalTimeDerivatives(context).CopyToVector()
        np.testing.assert_allclose(
            xdot,
            continuous_dynamics(np.concatenate([theta, theta_dot]), u, params),
            rtol=0,
            atol=1e-9,
        )


def test_urdf_names_and_colour():
    text = arm_urdf(name="ghost", rgba=(1.0, 0.5, 0.0, 0.3))
    assert '<robot name="ghost">' in text and 'rgba="1.0 0.5 0.0 0.3"' in text
    with pytest.raises(ValueError, match="rgba"):
        arm_urdf(rgba=(1.0, 0.0, 0.0))
