"""
The designer node: record ``(x_k, u_k)`` pairs, redesign on request, publish by one rule.

Node ``dc_designer`` declares the parameters (:mod:`dc_designer.node.settings`, and the
common ``executor`` and ``cpu_affinity``), subscribes ``/dc/input`` and ``/dc/state`` (into a
:class:`dc_designer.recording.recorder.PairRecorder`), publishes ``/dc/gain`` and
``/diagnostics`` (the contract: ``docs/interfaces.md``; also whenever a reader matches a
writer, since the plant's first step waits for the matched counts). An internal second node,
``dc_designer_service``, holds the service ``/dc_designer/redesign`` (std_srvs/Trigger) and
the auto-redesign timer. Each node is spun by its own executor in its own thread, so the
service callback can block on a solve while the recording callbacks keep running; the solve
itself runs in the solver process (:mod:`dc_designer.node.worker`).

Files in ``output_dir`` (default ``$ROS_HOME/dc_designer``, i.e. ``~/.ros/dc_designer``):
``dataset.npz`` (the kept pairs and the recorder's counters; written atomically every
``persist_every`` new pairs, at every redesign and at a clean shutdown, and reloaded at
start-up), ``design_NNNN.json`` (one per redesign, numbering continues after a restart) and
``latest.json`` (a copy of the newest). The service ``/dc_designer/export_bag``
(std_srvs/Trigger) writes the kept pairs and the published gains as a rosbag2 (MCAP) into
``output_dir/bag_<UTC time>``; with ``export_bag_on_persist`` every persist also rewrites
``output_dir/dataset_bag`` (:mod:`dc_designer.recording.bags`).

With ``publish: approve`` a gain the rule would publish is proposed instead: it goes to the
latched topic ``/dc_designer/proposal`` (``std_msgs/String``, JSON: the gain, its basis, the
validation bound, the Lyapunov coverage), and only a call of ``/dc_designer/approve``
publishes it on ``/dc/gain``; ``/dc_designer/reject`` drops it. A newer proposal replaces
an older one; a restart forgets a pending one.
"""

from concurrent.futures.process import BrokenProcessPool
import datetime
import json
import os
import re
import secrets
import shutil
import threading
import time

from dc_common.contract import (APPROVE_SERVICE_SUFFIX, DESIGNER_DIAGNOSTICS, DESIGNER_NODE,
                                DESIGNER_SERVICE_NODE, DIAGNOSTICS_DEPTH, DIAGNOSTICS_PERIOD_S,
                                DIAGNOSTICS_TOPIC, EXPORT_BAG_SERVICE_SUFFIX, GAIN_TOPIC,
                                INPUT_TOPIC, PROPOSAL_TOPIC_SUFFIX, REDESIGN_SERVICE_SUFFIX,
                                REJECT_SERVICE_SUFFIX, stamp_ns, STATE_TOPIC)
from dc_common.gain_message import gain_message
from dc_common.jsonable import json_ready
from dc_common.node_parameters import accepted, changes, refused
from dc_common.parameters import ParameterError
from dc_common.qos import GAIN_QOS, RECORDER_QOS
from dc_common.runtime import (ActiveNode, check_declared, declare_unchecked, parameter_values,
                               run_node)
from dc_designer.core.redesign import publish_statement
from dc_designer.core.results import failed_design
from dc_designer.node.settings import DESIGNER_PARAMETERS, designer_settings
from dc_designer.node.worker import redesign_reply, RedesignRequest, start_solver
from dc_designer.recording.bags import BagError, write_bag
from dc_designer.recording.datafiles import (DataFileError, load_dataset, save_dataset,
                                             save_json, set_aside)
from dc_designer.recording.provenance import Provenance, PROVENANCE_KEY, resume_decision
from dc_designer.recording.recorder import PairRecorder
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

DATASET_FILE = 'dataset.npz'
LATEST_FILE = 'latest.json'
DATASET_BAG = 'dataset_bag'
AUTO_TICK_S = 0.1
_READ_ONLY = tuple(spec.name for spec in DESIGNER_PARAMETERS if spec.read_only)


# Why a managed designer that is not active publishes nothing (it records and designs).
INACTIVE_NOTE = 'the designer is not active (lifecycle): nothing is published'


def _existing_iterations(output_dir):
    numbers = [int(match.group(1)) for match in
               (re.fullmatch(r'design_(\d+)\.json', name) for name in os.listdir(output_dir))
               if match]
    return max(numbers, default=0)


class DesignerLogic:
    """
    The designer's recording, redesign, services and diagnostics, mixed into an rclpy node.

    Shared by the plain :class:`DesignerNode` (:class:`dc_common.runtime.ActiveNode`) and the
    managed :class:`dc_designer.node.designer_lifecycle_node.ManagedDesignerNode`
    (``rclpy.lifecycle.LifecycleNode``): construction declares the parameters and creates
    the helper node, :meth:`_configure` checks the parameters and starts everything else.
    ``/dc/gain`` is a lifecycle publisher: while it is not activated, redesigns and
    recording go on but nothing is published (:attr:`active`).

    Constructed with the keyword arguments of :class:`rclpy.node.Node`; it raises
    :class:`dc_common.parameters.ParameterError` (the node destroyed first) when rclpy
    refuses a value at declaration, or on a bad ``executor`` or ``cpu_affinity``.
    """

    NODE_NAME = DESIGNER_NODE

    def __init__(self, **kwargs):
        super().__init__(DESIGNER_NODE, **kwargs)
        self._closing = False
        self.service_node = None
        self._pool = None
        self._persister = None
        try:
            # The CPU pinning (cpu_affinity) is applied here, before the solver process
            # starts: it inherits the affinity, and pins itself to the same CPUs as well.
            self.executor_kind, self.cpus = declare_unchecked(self, DESIGNER_PARAMETERS)
        except ParameterError:
            self.destroy_node()
            raise
        # Global arguments (a launch file's __node:= remap, -p overrides) are for the main
        # node only: the helper keeps its own name and has no parameters. It exists from
        # the start, so the process spins it from the start; configure adds its services.
        self.service_node = Node(DESIGNER_SERVICE_NODE, namespace=self.get_namespace(),
                                 context=self.context, use_global_arguments=False,
                                 start_parameter_services=False)

    @property
    def active(self):
        """Tell whether gains are published (``/dc/gain`` is activated)."""
        return self.gain_publisher.is_activated

    # -- set-up ---------------------------------------------------------------------------

    def _configure(self):
        """
        Check the parameters as a whole; open the data set, start recording and the solver.

        Raises
        ------
        dc_common.parameters.ParameterError
            A parameter is invalid, or ``output_dir/dataset.npz`` exists but cannot be read
            or (``resume: always``) does not fit the model.

        """
        self._settings = check_declared(self, DESIGNER_PARAMETERS, designer_settings)
        self._values = parameter_values(self, DESIGNER_PARAMETERS)
        for warning in self._settings.warnings:
            self.get_logger().warning(warning)
        settings = self._settings
        # Learned vertices know no model: the recorder takes the sizes from the data.
        model = settings.model
        self.n_x, self.n_u = (None, None) if model is None else (model.n_x, model.n_u)
        self.output_dir = settings.output_dir
        self.dataset_path = os.path.join(self.output_dir, DATASET_FILE)
        # The pairing horizon and the pending tables match the reader history: the input
        # queue may lag the state queue by as much as the history holds.
        self.recorder = PairRecorder(self.n_x, self.n_u, window=settings.window,
                                     state_bound=settings.state_bound,
                                     input_bound=settings.input_bound,
                                     late_horizon=RECORDER_QOS.depth,
                                     max_pending=2 * RECORDER_QOS.depth,
                                     step_tolerance=settings.step_tolerance)
        self._effort_is_applied = settings.state_effort == 'applied'
        self.provenance = self._open_dataset(settings)
        self._settings_lock = threading.Lock()
        self._redesign_lock = threading.Lock()
        self._persist_lock = threading.Lock()
        self._persist_due = threading.Event()
        self._persisted_at = self.recorder.samples
        self.iteration = _existing_iterations(self.output_dir)
        self.redesigns = 0
        self.published_gains = 0
        self._published_at = None  # pairs recorded in all when the last gain was published
        self._proposal = None  # publish: approve: the last proposal, while pending
        self.last_result = None
        self.last_redesign_s = None
        self._last_redesign_end = time.monotonic()
        self._redesign_running = False

        # The input subscription first: when both topics are ready in one wait, the
        # executor then takes u_k before x_{k+1}, so no in-time input is called late.
        # A match is reported at once (diagnostics): the plant's first step waits for it.
        matched = SubscriptionEventCallbacks(matched=self._on_matched)
        self._input_sub = self.create_subscription(JointState, INPUT_TOPIC, self._on_input,
                                                   RECORDER_QOS, event_callbacks=matched)
        self._state_sub = self.create_subscription(JointState, STATE_TOPIC, self._on_state,
                                                   RECORDER_QOS, event_callbacks=matched)
        self.gain_publisher = self.create_lifecycle_publisher(Float64MultiArray, GAIN_TOPIC,
                                                              GAIN_QOS)
        # A plain publisher: a proposal is only made while active, and a rejection while
        # inactive must still replace the pending record on the latched topic.
        self.proposal_publisher = self.create_publisher(String, '~' + PROPOSAL_TOPIC_SUFFIX,
                                                        GAIN_QOS)
        self._diagnostics_publisher = self.create_publisher(DiagnosticArray,
                                                            DIAGNOSTICS_TOPIC, DIAGNOSTICS_DEPTH)
        self._diagnostics_timer = self.create_timer(DIAGNOSTICS_PERIOD_S,
                                                    self.publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._persister = threading.Thread(target=self._persist_loop, name='dc_designer_persist',
                                           daemon=True)
        self._persister.start()
        self._start_pool()

        self.redesign_service = self.service_node.create_service(
            Trigger, self.get_name() + REDESIGN_SERVICE_SUFFIX, self._on_redesign)
        self.export_bag_service = self.service_node.create_service(
            Trigger, self.get_name() + EXPORT_BAG_SERVICE_SUFFIX, self._on_export_bag)
        self.approve_service = self.service_node.create_service(
            Trigger, self.get_name() + APPROVE_SERVICE_SUFFIX, self._on_approve)
        self.reject_service = self.service_node.create_service(
            Trigger, self.get_name() + REJECT_SERVICE_SUFFIX, self._on_reject)
        self._auto_timer = self.service_node.create_timer(AUTO_TICK_S, self._on_auto_tick)
        sizes = 'no model: n_x, n_u from the data' if model is None else \
            'model %s (n_x=%d, n_u=%d)' % (settings.model_name, self.n_x, self.n_u)
        self.get_logger().info('recording %s and %s for %s; %s; output_dir %s'
                               % (STATE_TOPIC, INPUT_TOPIC, sizes, settings.describe(),
                                  self.output_dir))

    def _start_pool(self):
        self._pool = start_solver(self.cpus)

    # -- parameters -----------------------------------------------------------------------

    def _on_set_parameters(self, parameters):
        candidate = dict(self._values)
        candidate.update({name: value for name, value in changes(parameters).items()
                          if name in self._values and name not in _READ_ONLY})
        try:
            settings = designer_settings(candidate)
        except ParameterError as error:
            return refused(error)
        with self._settings_lock:
            old_window = self._settings.window
            self._values, self._settings = candidate, settings
        if settings.window != old_window:
            self.recorder.set_window(settings.window)
        self.recorder.set_bounds(settings.state_bound, settings.input_bound)
        return accepted()

    def _open_dataset(self, settings):
        """Restore ``dataset.npz`` or set it aside (the ``resume`` rule); return the record."""
        stored, restored = None, 0
        if os.path.exists(self.dataset_path):
            try:
                data = load_dataset(self.dataset_path)
                stored = Provenance.from_dataset(data)
            except (DataFileError, ValueError) as error:
                raise ParameterError('output_dir', '%s cannot be read (%s); move it away or '
                                     'choose another output_dir'
                                     % (self.dataset_path, error)) from None
            resume, why = resume_decision(settings.resume, stored, settings.identity())
            if resume:
                try:
                    restored = self.recorder.restore(data)
                except DataFileError as error:
                    raise ParameterError('output_dir', '%s does not fit model %s (%s); move '
                                         'it away, choose another output_dir or set resume '
                                         'to never' % (self.dataset_path, settings.model_name,
                                                       error)) from None
                self.get_logger().info('restored %d pairs (%d recorded in all) from %s: %s'
                                       % (restored, self.recorder.samples, self.dataset_path,
                                          why))
            else:
                aside = set_aside(self.dataset_path)
                self.get_logger().warning('not resuming %s (%s): set aside as %s; recording '
                                          'afresh' % (self.dataset_path, why, aside))
                stored = None
        provenance = stored or Provenance(identity=settings.identity())
        unknown = self.recorder.samples if stored is None and restored else 0
        run = provenance.start_run(datetime.datetime.now(datetime.timezone.utc).isoformat(),
                                   settings.configuration(), unknown_pairs=unknown)
        self.get_logger().info('recording run %d' % run)
        return provenance

    @property
    def settings(self):
        """Return the validated settings in force."""
        with self._settings_lock:
            return self._settings

    # -- recording ------------------------------------------------------------------------

    def _on_state(self, message):
        # effort = the input the plant applied on the step that produced this state (the
        # dc_plant extension of the contract): the recorder's verdict on the pair before.
        # With state_effort: ignore (a robot's measured torques) the arrival rule decides.
        outcome = self.recorder.add_state(
            stamp_ns(message.header), message.position,
            applied=message.effort if self._effort_is_applied else None)
        self._note_outcome(outcome)

    def _on_input(self, message):
        outcome = self.recorder.add_input(stamp_ns(message.header), message.effort)
        self._note_outcome(outcome)

    def _note_outcome(self, outcome):
        """Act on what the recorder did with a message: persist when due, log a refusal."""
        if outcome.kind in ('paired', 'pending'):
            # A state may record the pair before it (once the plant's verdict is in), so
            # check the count on both kinds.
            every = self._settings.persist_every
            samples = self.recorder.samples
            if every and samples - self._persisted_at >= every:
                self._persisted_at = samples
                self._persist_due.set()
        elif outcome.kind == 'refused':
            self.get_logger().warning('refused: %s' % outcome.reason, throttle_duration_sec=5.0)
        elif outcome.kind == 'dropped_late':
            self.get_logger().info('dropped: %s' % outcome.reason, throttle_duration_sec=5.0)

    # -- persistence ----------------------------------------------------------------------

    def persist(self):
        """
        Write ``output_dir/dataset.npz`` atomically, with its provenance; return the path.

        With ``export_bag_on_persist`` the same data also go to ``output_dir/dataset_bag``.
        """
        with self._persist_lock:
            arrays = self.recorder.dataset_arrays()
            self.provenance.note_pairs(*self.recorder.recorded_range())
            arrays[PROVENANCE_KEY] = self.provenance.to_json()
            save_dataset(self.dataset_path, **arrays)
            gains = [dict(gain) for gain in self.provenance.gains]
        if self.settings.export_bag_on_persist and len(arrays['stamps']):
            try:
                self._replace_bag(os.path.join(self.output_dir, DATASET_BAG), arrays, gains)
            except BagError as error:
                self.get_logger().error('cannot export %s: %s' % (DATASET_BAG, error))
        return self.dataset_path

    def _bag_metadata(self):
        return {'dc_designer_node': self.get_fully_qualified_name(),
                'dc_designer_provenance': self.provenance.to_json()}

    def _replace_bag(self, target, arrays, gains):
        """Write the bag beside ``target``, then swap it in (the old one is removed after)."""
        token = secrets.token_hex(4)
        fresh = os.path.join(self.output_dir, '.%s.new-%s' % (os.path.basename(target), token))
        write_bag(fresh, arrays['X'], arrays['U'], arrays['X_next'], arrays['stamps'],
                  arrays.get('step_ns'), gains, self._bag_metadata())
        old = None
        if os.path.exists(target):
            old = os.path.join(self.output_dir, '.%s.old-%s' % (os.path.basename(target),
                                                                token))
            os.replace(target, old)
        os.replace(fresh, target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)

    def export_bag(self):
        """
        Write the kept pairs and the published gains as a rosbag2 (MCAP) in ``output_dir``.

        Returns
        -------
        dict
            :func:`dc_designer.recording.bags.write_bag`'s summary (``path``, ``pairs``, ...).

        Raises
        ------
        BagError
            No pair is kept yet, the step is not known, or the bag cannot be written.

        """
        with self._persist_lock:
            arrays = self.recorder.dataset_arrays()
            gains = [dict(gain) for gain in self.provenance.gains]
        if not len(arrays['stamps']):
            raise BagError('no recorded pair to export yet')
        if arrays.get('step_ns') is None:
            raise BagError('the step of the loop is not known yet (no two consecutive states)')
        when = datetime.datetime.now(datetime.timezone.utc).strftime('%Y%m%dT%H%M%S.%fZ')
        path = os.path.join(self.output_dir, 'bag_%s' % when)
        return write_bag(path, arrays['X'], arrays['U'], arrays['X_next'], arrays['stamps'],
                         arrays['step_ns'], gains, self._bag_metadata())

    def _on_export_bag(self, request, response):
        try:
            summary = self.export_bag()
        except (BagError, OSError) as error:
            response.success = False
            response.message = json.dumps({'exported': False, 'reason': str(error)})
            self.get_logger().error('export_bag: %s' % error)
            return response
        response.success = True
        response.message = json.dumps(dict(summary, exported=True))
        self.get_logger().info('exported %d pairs and %d gains to %s'
                               % (summary['pairs'], summary['gains'], summary['path']))
        return response

    def _persist_loop(self):
        while not self._closing:
            if self._persist_due.wait(timeout=0.5) and not self._closing:
                self._persist_due.clear()
                try:
                    self.persist()
                except OSError as error:
                    self.get_logger().error('cannot persist %s: %s' % (self.dataset_path, error))

    # -- redesign -------------------------------------------------------------------------

    def _on_redesign(self, request, response):
        body = self.redesign(trigger='service')
        response.success = bool(body['published'])
        response.message = json.dumps(body)
        return response

    def _on_auto_tick(self):
        if not self.active:
            return
        period = self.settings.auto_redesign_period_s
        if period > 0 and time.monotonic() - self._last_redesign_end >= period:
            self.redesign(trigger='timer')

    def _solve(self, snapshot, settings, pairs_under_gain=None):
        """
        Run the redesign step in the solver process; return ``(body, K or None, u_bar)``.

        The data go to the design centred on the operating point (``x - x_eq``,
        ``u - u_eq``): the gain acts on the deviations, as the controller applies it.
        """
        try:
            x_eq, u_eq = settings.operating_point(snapshot.X.shape[1], snapshot.U.shape[1])
        except ParameterError as error:
            return failed_design(settings.config, 'bad_input', str(error),
                                 n_samples=len(snapshot.X)).to_json_dict(), None, None
        request = RedesignRequest(X=snapshot.X - x_eq, U=snapshot.U - u_eq,
                                  X_next=None if snapshot.X_next is None else
                                  snapshot.X_next - x_eq,
                                  model=settings.model,
                                  config=settings.config, accept=settings.accept,
                                  limits=settings.limits,
                                  pairs_under_gain=pairs_under_gain, seed=self.iteration,
                                  publish_unproven=settings.publish_unproven,
                                  offset=settings.offset)
        try:
            reply = self._pool.submit(redesign_reply, request).result()
            return reply.body, reply.K, reply.offset
        except BrokenProcessPool as error:
            reason = 'the solver process died (%s); a new one is started' % (error,)
            self._pool.shutdown(wait=False, cancel_futures=True)
            if not self._closing:
                self._start_pool()
        except Exception as error:  # noqa: B902 -- any failure in the worker is reported
            reason = 'the design raised %s: %s' % (type(error).__name__, error)
        return failed_design(settings.config, 'solver_error', reason,
                             n_samples=len(snapshot.X)).to_json_dict(), None, None

    def redesign(self, trigger='call'):
        """
        Design from the recorded pairs, save the results, publish by the rule of the reply.

        The rule (:func:`dc_designer.core.redesign.publish_decision`): a certified gain, a
        validated one, or with ``publish_unproven`` any.

        Returns
        -------
        dict
            The ``design --json`` object plus ``iteration``, ``samples`` (pairs recorded in
            all), ``published`` and ``trigger``; it is also the service's response message.

        """
        with self._redesign_lock:
            self._redesign_running = True
            started = time.perf_counter()
            try:
                return self._redesign(trigger, started)
            finally:
                self._redesign_running = False
                self.last_redesign_s = time.perf_counter() - started
                self._last_redesign_end = time.monotonic()

    def _redesign(self, trigger, started):
        settings = self.settings
        self.iteration += 1
        self.redesigns += 1
        iteration = self.iteration
        snapshot = self.recorder.snapshot()
        samples = self.recorder.samples
        n = snapshot.X.shape[0]
        K = offset = None
        if n < settings.min_samples:
            result = failed_design(settings.config, 'bad_input', 'only %d recorded pairs; '
                                   'min_samples is %d' % (n, settings.min_samples),
                                   n_samples=n).to_json_dict()
        else:
            under_gain = None if self._published_at is None else \
                samples - self._published_at
            result, K, offset = self._solve(snapshot, settings, under_gain)
        publishable = bool(K is not None
                           and np.shape(K) == (self.recorder.n_u, self.recorder.n_x)
                           and np.all(np.isfinite(K)) and not self._closing and self.active)
        propose = publishable and settings.publish == 'approve'
        publish = publishable and not propose
        with self._persist_lock:
            self.provenance.note_pairs(*self.recorder.recorded_range())
            # The n pairs of the snapshot, counted from the newest pair recorded now.
            runs = self.provenance.runs_of_newest(n + self.recorder.samples - samples)
            if publish:
                self._note_gain(K, offset, result.get('publish_basis', 'none'), samples)
        body = json_ready(dict(result, iteration=iteration, samples=samples, data_runs=runs,
                               published=publish, trigger=trigger))
        if propose:
            body.update(proposed=True, proposal=iteration)
        if K is not None and not self.active:
            body['not_published'] = INACTIVE_NOTE
        try:
            self.persist()
            save_json(os.path.join(self.output_dir, 'design_%04d.json' % iteration), body)
            save_json(os.path.join(self.output_dir, LATEST_FILE), body)
        except OSError as error:
            self.get_logger().error('cannot write the results of redesign %d to %s: %s'
                                    % (iteration, self.output_dir, error))
        if publish:
            self.gain_publisher.publish(gain_message(K, offset))
            self.published_gains += 1
            self._published_at = self.recorder.samples
        if propose:
            self._propose(iteration, K, body, offset)
        self.last_result = body
        accept = body.get('accept')
        self.get_logger().info(
            'redesign %d (%s): samples %d (used %d), status %s, K %s%s, basis %s: %s, %.0f ms%s%s'
            % (iteration, trigger, samples, n, body['status'],
               np.array2string(np.asarray(K), precision=4) if publish else 'none',
               '' if offset is None or not publish else ', u_bar %s'
               % np.array2string(np.asarray(offset), precision=4),
               body.get('publish_basis', 'none'), publish_statement(body),
               1000 * (time.perf_counter() - started),
               '' if body.get('reason') is None else ', reason: %s' % body['reason'],
               ', acceptance test: %s' % accept['reason']
               if accept is not None and accept['accepted'] else ''))
        return body

    def _note_gain(self, K, offset, basis, samples):
        """Record a policy about to be published in the provenance (under the persist lock)."""
        self.provenance.note_gain(
            K, basis, samples, stamp=self.recorder.recorded_range()[1],
            published_utc=datetime.datetime.now(datetime.timezone.utc).isoformat(),
            u_bar=offset)

    # -- operator approval ----------------------------------------------------------------

    def _propose(self, iteration, K, body, offset=None):
        """Make ``K`` (and ``u_bar``) the pending proposal and show it on ``~/proposal``."""
        validation = body.get('publish_validation') or {}
        record = {'proposal': iteration, 'status': 'pending',
                  'K': np.asarray(K, dtype=float).tolist(),
                  'u_bar': None if offset is None else np.asarray(offset, float).tolist(),
                  'publish_basis': body.get('publish_basis', 'none'),
                  'statement': publish_statement(body),
                  'certified_scope': body.get('certified_scope', 'none'),
                  'divergence_upper': validation.get('divergence_upper'),
                  'validation': body.get('publish_validation'),
                  'lyapunov_scope': body.get('lyapunov_scope'),
                  'n_samples': body.get('n_samples'),
                  'proposed_utc': datetime.datetime.now(datetime.timezone.utc).isoformat()}
        superseded = self._proposal
        self._proposal = record
        self._show_proposal(record)
        self.get_logger().info('proposal %d: K %s, basis %s: %s; waiting for %s%s'
                               % (iteration, np.array2string(np.asarray(K), precision=4),
                                  record['publish_basis'], record['statement'],
                                  self.get_name() + APPROVE_SERVICE_SUFFIX,
                                  '' if superseded is None else ' (proposal %d superseded)'
                                  % superseded['proposal']))

    def _show_proposal(self, record):
        self.proposal_publisher.publish(String(data=json.dumps(json_ready(record),
                                                               allow_nan=False)))

    def approve(self):
        """
        Publish the pending proposal on ``/dc/gain``; return the reply dict.

        ``approved`` is false (and nothing is published) when no proposal is pending.
        """
        with self._redesign_lock:
            record = self._proposal
            if not self.active:
                return {'approved': False, 'reason': INACTIVE_NOTE}
            if record is None:
                return {'approved': False, 'reason': 'no pending proposal'}
            K = np.asarray(record['K'], dtype=float)
            samples = self.recorder.samples
            with self._persist_lock:
                self._note_gain(K, record['u_bar'], record['publish_basis'], samples)
            self.gain_publisher.publish(gain_message(K, record['u_bar']))
            self.published_gains += 1
            self._published_at = self.recorder.samples
            self._proposal = None
            record = dict(record, status='approved',
                          decided_utc=datetime.datetime.now(datetime.timezone.utc).isoformat())
            self._show_proposal(record)
        try:
            self.persist()
        except OSError as error:
            self.get_logger().error('cannot persist %s: %s' % (self.dataset_path, error))
        self.get_logger().info('proposal %d approved: K %s published'
                               % (record['proposal'], np.array2string(K, precision=4)))
        return {'approved': True, 'proposal': record['proposal'], 'K': record['K'],
                'publish_basis': record['publish_basis']}

    def reject(self):
        """Drop the pending proposal; return the reply dict (``rejected`` false if none)."""
        with self._redesign_lock:
            record = self._proposal
            if record is None:
                return {'rejected': False, 'reason': 'no pending proposal'}
            self._proposal = None
            record = dict(record, status='rejected',
                          decided_utc=datetime.datetime.now(datetime.timezone.utc).isoformat())
            self._show_proposal(record)
        self.get_logger().info('proposal %d rejected' % record['proposal'])
        return {'rejected': True, 'proposal': record['proposal']}

    def _on_approve(self, request, response):
        reply = self.approve()
        response.success = reply['approved']
        response.message = json.dumps(reply)
        return response

    def _on_reject(self, request, response):
        reply = self.reject()
        response.success = reply['rejected']
        response.message = json.dumps(reply)
        return response

    # -- diagnostics ----------------------------------------------------------------------

    def diagnostics_values(self):
        """Return the diagnostics key-value pairs as a dict of strings."""
        counts = self.recorder.counters()
        last = self.last_result or {}
        solve_s = last.get('total_time_s')
        values = {
            'samples': str(counts['samples']),
            'unpaired': str(counts['unpaired']),
            'dropped_late': str(counts['dropped_late']),
            'last_status': str(last.get('status', 'none')),
            'last_solve_ms': '%.1f' % (1000 * solve_s) if solve_s is not None else 'nan',
            'last_certified_scope': str(last.get('certified_scope', 'none')),
            'last_publish_basis': str(last.get('publish_basis', 'none')),
            'refused_messages': str(counts['refused']),
            'redesigns': str(self.redesigns),
            'published_gains': str(self.published_gains),
            'kept_pairs': str(counts['kept']),
            'pending_states': str(counts['pending_states']),
            'pending_inputs': str(counts['pending_inputs']),
            'reordered_pairs': str(counts['reordered']),
            'last_redesign_ms': ('%.1f' % (1000 * self.last_redesign_s)
                                 if self.last_redesign_s is not None else 'nan'),
            'redesign_running': str(self._redesign_running).lower(),
            'pending_proposal': ('none' if self._proposal is None
                                 else str(self._proposal['proposal'])),
            'output_dir': self.output_dir,
            'matched_state_publishers': str(self._state_sub.get_publisher_count()),
            'matched_input_publishers': str(self._input_sub.get_publisher_count()),
        }
        return {key: values[key] for key in DESIGNER_DIAGNOSTICS}

    def _on_matched(self, status):
        self.publish_diagnostics()

    def publish_diagnostics(self):
        """Publish one DiagnosticArray with one status named after this node."""
        values = self.diagnostics_values()
        status = DiagnosticStatus(name=self.get_name(), hardware_id=self.get_name())
        last = self.last_result
        if last is not None and not last['published']:
            status.level = DiagnosticStatus.WARN
            status.message = 'last redesign published no gain: %s' % last['status']
        else:
            status.level = DiagnosticStatus.OK
            status.message = 'recording; %s pairs' % values['samples']
        status.values = [KeyValue(key=key, value=value) for key, value in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_publisher.publish(array)

    # -- shutdown -------------------------------------------------------------------------

    def destroy_node(self):
        """Persist the data set, stop the worker and the helper node, destroy the node."""
        if not self._closing:
            self._closing = True
            if self._persister is not None:
                self._persist_due.set()
                self._persister.join(timeout=5.0)
                try:
                    self.persist()
                except OSError as error:
                    self.get_logger().error('cannot persist %s at shutdown: %s'
                                            % (self.dataset_path, error))
            if self._pool is not None:
                processes = list((getattr(self._pool, '_processes', None) or {}).values())
                self._pool.shutdown(wait=False, cancel_futures=True)
                for process in processes:
                    process.join(timeout=2.0)
                    if process.is_alive():
                        # A solve still running would hold the shutdown; the process is ours.
                        process.terminate()
                        process.join(timeout=2.0)
            if self.service_node is not None:
                self.service_node.destroy_node()
        return super().destroy_node()


class DesignerNode(DesignerLogic, ActiveNode):
    """
    Record pairs, redesign on ``/dc_designer/redesign``, publish certified or validated gains.

    Active from its start (no transitions).

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.node.Node` (e.g. ``context``, ``parameter_overrides``).

    Raises
    ------
    dc_common.parameters.ParameterError
        A parameter is invalid at start-up, or ``output_dir/dataset.npz`` exists but cannot
        be read or (``resume: always``) does not fit the model (the node is destroyed before
        raising).

    """

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        try:
            self._configure()
        except BaseException:
            self.destroy_node()
            raise


def main(args=None):
    """Run the designer until SIGINT/SIGTERM: the recorder node, the service node beside it."""
    run_node(DesignerNode, args, background_nodes=lambda node: [node.service_node])


if __name__ == '__main__':
    main()
