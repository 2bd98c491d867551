"""ArduSub's motor outputs as pulse widths: what SERVO_OUTPUT_RAW carries of motors 1-4."""

from __future__ import annotations

import numpy as np

__all__ = ["MOT_PWM_MAX_US", "MOT_PWM_MIN_US", "motor_pwm_us", "motors_pwm_us"]

#: MOT_PWM_MIN / MOT_PWM_MAX, ArduSub's defaults (µs).
MOT_PWM_MIN_US, MOT_PWM_MAX_US = 1100, 1900


def motor_pwm_us(output: float) -> int:
    """``AP_Motors6DOF::calc_thrust_to_pwm``: ``constrain_int16(1500 + thrust_in * 400,
    min, max)`` of a motor output in [-1, 1] (the float truncated to an integer, as C++'s
    conversion to int16_t does)."""
    return min(max(int(1500 + output * 400), MOT_PWM_MIN_US), MOT_PWM_MAX_US)


def motors_pwm_us(outputs: np.ndarray) -> tuple[int, ...]:
    """:func:`motor_pwm_us` of each motor output ``(n,)`` (SERVO_OUTPUT_RAW's first values)."""
    return tuple(motor_pwm_us(float(v)) for v in outputs)
