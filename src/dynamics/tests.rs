use super::*;

fn reference_body() -> RigidBody {
    RigidBody::new(
        2.0,
        Matrix3::from_diagonal(&Vector3::new(0.0217, 0.0217, 0.040)),
    )
    .unwrap()
}

fn run(
    body: &RigidBody,
    x0: RigidBodyState,
    wrench: Wrench,
    h: f64,
    seconds: f64,
) -> RigidBodyState {
    let steps = (seconds / h).round() as usize;
    (0..steps).fold(x0, |x, _| body.step(&x, &wrench, h, Integrator::Rk4))
}

#[test]
fn falls_freely_with_gravity_when_no_force_acts() {
    let body = reference_body();
    let x = run(
        &body,
        RigidBodyState::default(),
        Wrench::default(),
        1e-3,
        2.0,
    );
    let expected_down = 0.5 * STANDARD_GRAVITY_M_S2 * 4.0;
    assert!(
        (x.position_ned_m.z - expected_down).abs() < 1e-9,
        "{}",
        x.position_ned_m
    );
    assert!((x.velocity_body_m_s.z - 2.0 * STANDARD_GRAVITY_M_S2).abs() < 1e-9);
    assert!(x.position_ned_m.xy().norm() < 1e-12);
}

#[test]
fn free_fall_is_the_same_whatever_the_attitude() {
    let body = reference_body();
    let tilted = RigidBodyState {
        attitude: *UnitQuaternion::from_euler_angles(0.4, -0.3, 2.0).quaternion(),
        ..Default::default()
    };
    let x = run(&body, tilted, Wrench::default(), 1e-3, 1.0);
    let v_ned = x.velocity_ned_m_s();
    assert!((v_ned - Vector3::new(0.0, 0.0, STANDARD_GRAVITY_M_S2)).norm() < 1e-9);
}

#[test]
fn holds_still_when_thrust_balances_weight() {
    let body = reference_body();
    let hover = Wrench {
        force_body_n: Vector3::new(0.0, 0.0, -body.mass_kg() * STANDARD_GRAVITY_M_S2),
        moment_body_nm: Vector3::zeros(),
    };
    let start = RigidBodyState {
        position_ned_m: Vector3::new(1.0, -2.0, -5.0),
        ..Default::default()
    };
    let x = run(&body, start, hover, 1e-3, 10.0);
    assert!((x.position_ned_m - start.position_ned_m).norm() < 1e-12);
    assert!(x.velocity_body_m_s.norm() < 1e-12);
}

#[test]
fn torque_free_rotation_conserves_energy_and_angular_momentum() {
    // A full (non-diagonal) tensor and a tumbling start about no principal axis.
    let inertia = Matrix3::new(
        0.0217, 0.0011, -0.0007, 0.0011, 0.0250, 0.0004, -0.0007, 0.0004, 0.0400,
    );
    let body = RigidBody::new(2.0, inertia).unwrap();
    let start = RigidBodyState {
        rates_body_rad_s: Vector3::new(1.5, -0.8, 0.6),
        ..Default::default()
    };
    let energy0 = body.rotational_energy_j(&start);
    let momentum0 = body.angular_momentum_ned(&start);
    let x = run(&body, start, Wrench::default(), 1e-3, 10.0);
    assert!((body.rotational_energy_j(&x) - energy0).abs() < 1e-9);
    assert!((body.angular_momentum_ned(&x) - momentum0).norm() < 1e-9);
    // It really tumbled: the body rates changed direction.
    assert!((x.rates_body_rad_s - start.rates_body_rad_s).norm() > 0.1);
}

#[test]
fn rigid_body_rk4_converges_with_order_four() {
    let body = reference_body();
    let start = RigidBodyState {
        velocity_body_m_s: Vector3::new(3.0, -1.0, 0.5),
        rates_body_rad_s: Vector3::new(2.0, 1.0, -3.0),
        ..Default::default()
    };
    let wrench = Wrench {
        force_body_n: Vector3::new(0.5, 0.0, -15.0),
        moment_body_nm: Vector3::new(0.01, -0.02, 0.005),
    };
    let reference = run(&body, start, wrench, 1.0 / 4096.0, 1.0);
    let error = |h: f64| {
        let x = run(&body, start, wrench, h, 1.0);
        (x.position_ned_m - reference.position_ned_m).norm()
            + (x.rates_body_rad_s - reference.rates_body_rad_s).norm()
    };
    let order = (error(1.0 / 32.0) / error(1.0 / 64.0)).log2();
    assert!((order - 4.0).abs() < 0.25, "observed order {order}");
}

#[test]
fn refuses_negative_or_zero_mass() {
    let inertia = Matrix3::from_diagonal(&Vector3::new(0.02, 0.02, 0.04));
    assert_eq!(
        RigidBody::new(-2.0, inertia),
        Err(DynamicsError::Mass(-2.0))
    );
    assert!(matches!(
        RigidBody::new(0.0, inertia),
        Err(DynamicsError::Mass(_))
    ));
    assert!(matches!(
        RigidBody::new(f64::NAN, inertia),
        Err(DynamicsError::Mass(_))
    ));
}

#[test]
fn refuses_zero_or_unphysical_inertia() {
    assert!(matches!(
        RigidBody::new(2.0, Matrix3::zeros()),
        Err(DynamicsError::InertiaNotPhysical(_))
    ));
    let flat = Matrix3::from_diagonal(&Vector3::new(0.02, 0.0, 0.04));
    assert!(matches!(
        RigidBody::new(2.0, flat),
        Err(DynamicsError::InertiaNotPhysical(_))
    ));
    let impossible = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.05));
    assert!(matches!(
        RigidBody::new(2.0, impossible),
        Err(DynamicsError::InertiaNotPhysical(_))
    ));
    let skew = Matrix3::new(0.02, 0.001, 0.0, 0.0, 0.02, 0.0, 0.0, 0.0, 0.04);
    assert!(matches!(
        RigidBody::new(2.0, skew),
        Err(DynamicsError::InertiaNotSymmetric(_))
    ));
    let nan = Matrix3::from_diagonal(&Vector3::new(0.02, f64::NAN, 0.04));
    assert!(matches!(
        RigidBody::new(2.0, nan),
        Err(DynamicsError::InertiaNonFinite(_))
    ));
}
