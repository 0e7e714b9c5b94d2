"""fk_node: strut-length feedback -> pose estimate and platform twist.

Subscribes ``strut_feedback`` (JointState: position l [m], velocity l̇
[m/s]) and ``setpoint/pose`` (the commanded pose, used only to re-seed; ik_node
publishes it every ``pose_decimation``-th tick, so the re-seed is at most a few
ms old: far inside the Newton-Raphson basin).
Each feedback message is one ``kinematics.forward_kinematics`` call
(Newton-Raphson (27)–(29)) warm-started from the last estimate; tolerance,
iteration limit and the divergence guard (largest step away from the guess)
are parameters.  Only converged solutions are published: ``pose_estimate``
(PoseStamped) and ``twist_estimate`` (TwistStamped, (ẋ; ω) = J₁ l̇, i.e. the
solve of J₁⁻¹ (ẋ; ω) = l̇ (13)), both with the feedback's stamp.  After a
failure the solve is retried once from the commanded pose, and the next
feedback starts from there too.  Iterations, residual, cond(J₁⁻¹) and the
failures by reason go to /diagnostics.
"""
from __future__ import annotations

import numpy as np

from .common import ERROR, HexapodNode, OK, ParamSpec, RawInput, run, STAMP_PARAMS, WARN
from .. import cdr
from .. import conversions as cv
from .. import kinematics as kin

NODE_NAME = 'fk_node'


class FkNode(HexapodNode):
    NODE_NAME = NODE_NAME
    PARAMS = (
        ParamSpec('world_frame', 'world', 'frame_id of the estimates (W)', read_only=True),
        ParamSpec('tolerance', 1e-9, 'convergence: largest strut length residual l(q) - l_measured of a '
                  'solution', 'm',
                  range=(1e-14, 1e-3), positive=True),
        ParamSpec('max_iterations', 20, 'Newton-Raphson iteration limit per feedback message', '',
                  range=(1, 1000)),
        ParamSpec('max_step', 0.05, 'divergence guard: largest change of any coordinate from the '
                  'initial guess (a servo step moves far less)', 'm or rad', range=(1e-6, 2.0),
                  positive=True),
        ParamSpec('initial_guess', lambda model: model.home_pose.tolist(),
                  'first guess [X, Y, Z, phi, theta, psi] (default: the machine home pose)',
                  'm, rad', length=6, read_only=True),
        *STAMP_PARAMS,
    )

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        c = self.contract
        self.strut_names = c.joints('strut_feedback')
        self.guess = np.array(self.p.initial_guess, dtype=float)
        self.estimate = None            # last converged pose
        self.commanded = None           # last commanded pose (setpoint/pose)
        self.reseed = False
        self.fb_guard = self.stamp_guard()
        self.sp_guard = self.stamp_guard()
        self.solved = 0
        self.failures = {}
        self.last_failure = ''
        self.last_iterations = 0
        self.max_iterations_seen = 0
        self.last_residual = float('nan')
        self.consecutive_failures = 0
        self.w_pose = cdr.PoseStampedWriter(self.p.world_frame)       # serialized per feedback
        self.w_twist = cdr.TwistStampedWriter(self.p.world_frame)
        self.pub_pose = self.publisher('pose_estimate')
        self.pub_twist = self.publisher('twist_estimate')
        self.in_fb = RawInput.joint_state(self.strut_names, c.msg_type('strut_feedback'),
                                          self.bounds.joint_state)
        self.subscription('strut_feedback', self.on_feedback, raw=True)
        self.subscription('setpoint_pose', self.on_setpoint)
        self.get_logger().info('ready')

    def on_setpoint(self, msg):
        ref = self.estimate if self.estimate is not None else self.guess
        q = cv.pose_from_msg(msg, self.p.world_frame, reference=ref, bounds=self.bounds.pose)
        self.sp_guard.take(cv.header_stamp_ns(msg), self.now_ns())
        self.commanded = q

    def solve(self, l, guess):
        p = self.p
        return kin.forward_kinematics(self.model, l, guess, tol=p.tolerance, max_iter=p.max_iterations,
                                      max_step=p.max_step)

    def on_feedback(self, raw):
        stamp, (l, ld) = self.in_fb(raw)
        self.fb_guard.take(stamp, self.now_ns())
        guess = self.commanded if (self.reseed and self.commanded is not None) else self.guess
        r = self.solve(l, guess)
        if not r.converged and self.commanded is not None and guess is not self.commanded:
            self.note_failure(r)
            r = self.solve(l, self.commanded)                  # re-seed from the command
        if not r.converged:
            self.note_failure(r)
            self.reseed = True
            self.consecutive_failures += 1
            self.diag.soon()
            return
        self.reseed = False
        self.consecutive_failures = 0
        q = r.q
        self.guess = self.estimate = q
        self.solved += 1
        self.last_iterations = int(r.iterations)
        self.max_iterations_seen = max(self.max_iterations_seen, self.last_iterations)
        self.last_residual = float(r.residual)
        twist = np.linalg.solve(kin.inverse_jacobian_1(self.model, q), ld)     # (13)
        self.pub_pose.publish(cv.pose_stamped_bytes(self.w_pose, q, stamp))
        self.pub_twist.publish(self.w_twist.encode(stamp, twist))

    def note_failure(self, r):
        reason = str(r.reason)
        self.failures[reason] = self.failures.get(reason, 0) + 1
        self.last_failure = (f'{reason} after {int(r.iterations)} iterations, '
                             f'residual {float(r.residual):.3g} m')
        self.log.warn(f'fk.{reason}', f'forward kinematics failed: {self.last_failure}')

    def diagnostic_status(self):
        vals = {'solved': self.solved, 'last_iterations': self.last_iterations,
                'max_iterations_seen': self.max_iterations_seen,
                'last_residual_m': self.last_residual,
                'failures_total': sum(self.failures.values())}
        vals.update({f'failures.{k}': v for k, v in sorted(self.failures.items())})
        if self.last_failure:
            vals['last_failure'] = self.last_failure
        level, msg = OK, 'tracking'
        if self.estimate is not None:
            vals['cond_J1_inv'] = float(np.linalg.cond(kin.inverse_jacobian_1(self.model, self.estimate)))
            vals['estimate'] = np.round(self.estimate, 9).tolist()
        else:
            level, msg = WARN, 'no estimate yet (waiting for strut_feedback)'
        if self.consecutive_failures:
            level, msg = ERROR, f'forward kinematics failing ({self.consecutive_failures} in a row): ' \
                                f'{self.last_failure}'
        return level, msg, vals


def main(args=None):
    return run(FkNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
