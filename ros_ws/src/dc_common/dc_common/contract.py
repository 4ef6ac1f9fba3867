"""
The loop's interface contract in code: names and diagnostics keys (plain data, no rclpy).

Every node, tool and test takes these from here; ``docs/interfaces.md`` is the same contract
for people. The loop's topics carry common_interfaces types only (no custom interface
package): ``sensor_msgs/JointState`` for states and inputs, ``std_msgs/Float64MultiArray``
for gains (its layout: :mod:`dc_common.gain_wire`), ``diagnostic_msgs/DiagnosticArray``.
Their QoS profiles are rclpy objects, so they live in :mod:`dc_common.qos`: the pure parts
(the bag export, the experiments) read the names here without importing rclpy.
"""

STATE_TOPIC = '/dc/state'
INPUT_TOPIC = '/dc/input'
GAIN_TOPIC = '/dc/gain'
DIAGNOSTICS_TOPIC = '/diagnostics'

PLANT_NODE = 'dc_plant'
CONTROLLER_NODE = 'dc_controller'
BRIDGE_NODE = 'dc_bridge'
DESIGNER_NODE = 'dc_designer'
# The designer's helper node that holds the redesign service (it may block on a solve).
DESIGNER_SERVICE_NODE = 'dc_designer_service'
# Relative to the designer's namespace: /dc_designer/redesign for the default name.
REDESIGN_SERVICE_SUFFIX = '/redesign'
REDESIGN_SERVICE = '/' + DESIGNER_NODE + REDESIGN_SERVICE_SUFFIX
EXPORT_BAG_SERVICE_SUFFIX = '/export_bag'
EXPORT_BAG_SERVICE = '/' + DESIGNER_NODE + EXPORT_BAG_SERVICE_SUFFIX
# Operator approval (publish: approve): the last proposal, and its verdict.
APPROVE_SERVICE_SUFFIX = '/approve'
REJECT_SERVICE_SUFFIX = '/reject'
APPROVE_SERVICE = '/' + DESIGNER_NODE + APPROVE_SERVICE_SUFFIX
REJECT_SERVICE = '/' + DESIGNER_NODE + REJECT_SERVICE_SUFFIX
PROPOSAL_TOPIC_SUFFIX = '/proposal'
# The controller's supervisor (supervise: true): its last event, latched.
SUPERVISOR_TOPIC_SUFFIX = '/supervisor'
SUPERVISOR_TOPIC = '/' + CONTROLLER_NODE + SUPERVISOR_TOPIC_SUFFIX
PROPOSAL_TOPIC = '/' + DESIGNER_NODE + PROPOSAL_TOPIC_SUFFIX
PLANT_RESET_SERVICE = '~/reset'

DIAGNOSTICS_DEPTH = 10
DIAGNOSTICS_PERIOD_S = 1.0

# Names of the state and input entries in JointState.name: x1.., u1..
STATE_NAME_PREFIX = 'x'
INPUT_NAME_PREFIX = 'u'

# The keys of each node's DiagnosticStatus (values are strings), in the order published.
PLANT_DIAGNOSTICS = ('step', 'max_abs_x', 'diverged', 'late_inputs', 'refused_inputs', 'mode',
                     'halted', 'finished', 'started', 'stale_inputs', 'divergences',
                     'saturated_steps', 'last_failure')
CONTROLLER_DIAGNOSTICS = ('gain_version', 'gain', 'refused_gains', 'refused_states',
                          'gain_source', 'last_refusal', 'inputs_published', 'supervisor',
                          'reverts', 'last_supervisor_event', 'clipped_steps', 'offset',
                          'matched_state_publishers', 'matched_input_subscriptions')
BRIDGE_DIAGNOSTICS = ('joint_states', 'refused_joint_states', 'states_published',
                      'missed_ticks', 'commands_forwarded', 'stale_inputs', 'refused_inputs',
                      'last_refusal')
DESIGNER_DIAGNOSTICS = ('samples', 'unpaired', 'dropped_late', 'last_status', 'last_solve_ms',
                        'last_certified_scope', 'last_publish_basis', 'refused_messages',
                        'redesigns',
                        'published_gains', 'kept_pairs', 'pending_states', 'pending_inputs',
                        'reordered_pairs', 'last_redesign_ms', 'redesign_running',
                        'pending_proposal', 'output_dir', 'matched_state_publishers',
                        'matched_input_publishers')


def command_topic(controller):
    """Return ``/<controller>/commands``: a forward_command_controller's command topic."""
    return '/%s/commands' % controller


def entry_names(prefix, count):
    """Return the ``JointState.name`` entries ``[prefix1, prefix2, ...]`` of ``count`` values."""
    return ['%s%d' % (prefix, index + 1) for index in range(count)]


def stamp_ns(header):
    """Return a message header's stamp in integer nanoseconds."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
