"""The training loop: epochs of optimizer steps with iteration-level resume, evaluation,
best checkpoints, a NaN/inf guard and a clean stop on Ctrl-C / SIGTERM."""
from __future__ import annotations

import contextlib
import math
import os
import signal
import time
from typing import Any, Dict, Optional, Tuple

import torch
from torch import nn

from .. import __version__
from ..errors import BevstackError, ConfigValueError
from .build import (build_dataloader, build_dataset, build_eval_dataloader, build_model,
                    default_device)
from .checkpoint import (get_rng_state, load_checkpoint, load_model_weights, remove_stale_temp_files,
                         save_checkpoint, set_rng_state, unwrap_model)
from .dist import (all_gather_object, all_reduce_dict, any_across_ranks, barrier, get_rank,
                   get_world_size, is_dist, is_main_process)
from .evaluator import build_metrics, run_inference, to_device
from .host_memory import keep_freed_memory
from .logger import RunLogger, peak_memory_mb
from .optim import build_optimizer, clip_grads
from .schedulers import build_scheduler

__all__ = ['Runner', 'NonFiniteLossError', 'TrainingInterrupted', 'parse_losses', 'lower_is_better']


class NonFiniteLossError(BevstackError, RuntimeError):
    """A loss term became NaN/inf; the message names the iteration, the term and the checkpoint."""

    exit_code = 3


class TrainingInterrupted(BevstackError, RuntimeError):
    """Ctrl-C / SIGTERM: the state was saved to ``latest.pth``."""

    exit_code, label = 130, 'interrupted'


def parse_losses(losses: Dict[str, torch.Tensor]) -> Tuple[torch.Tensor, Dict[str, torch.Tensor]]:
    """Sum every key containing 'loss' (the model's terms are already weighted)."""
    if not isinstance(losses, dict):
        raise TypeError(f"model(batch, mode='loss') must return a dict of named losses, got "
                        f'{type(losses).__name__}')
    terms = {k: v for k, v in losses.items() if 'loss' in k}
    if not terms:
        raise KeyError(f"model(batch, mode='loss') returned no key containing 'loss': {sorted(losses)}")
    for k, v in terms.items():
        if not isinstance(v, torch.Tensor) or v.numel() != 1:
            raise TypeError(f"loss term '{k}' must be a scalar tensor, got {getattr(v, 'shape', v)!r}")
    return sum(terms.values()), terms


LOWER_IS_BETTER = ('ADE', 'FDE', 'MR', 'mATE', 'mASE', 'mAOE', 'mAVE', 'mAAE', 'loss', 'error', 'MAE')


def lower_is_better(key: str) -> bool:
    return any(tag in key.split('/')[-1] for tag in LOWER_IS_BETTER)


class Runner:
    """Builds everything a config describes and trains it (see docs/training.md)."""

    def __init__(self, cfg, work_dir: str, seed: int = 0, amp: bool = False,
                 logger: Optional[RunLogger] = None):
        self.cfg, self.work_dir, self.seed = cfg, work_dir, int(seed)
        self.device = default_device()
        self.rank, self.world_size = get_rank(), get_world_size()
        data = cfg.get('data') or {}
        self.samples_per_gpu = int(data.get('samples_per_gpu', 1))
        self.workers_per_gpu = int(data.get('workers_per_gpu', 0))
        self.accumulate_steps = int(cfg.get('accumulate_steps', 1))
        self.max_epochs = int((cfg.get('runner') or {}).get('max_epochs', 1))
        self.log_interval = int((cfg.get('log_config') or {}).get('interval', 10))
        ckpt_cfg = cfg.get('checkpoint_config') or {}
        self.ckpt_interval = int(ckpt_cfg.get('interval', 1))
        self.latest_every = int(ckpt_cfg.get('iter_interval', 0))
        self.eval_cfg = dict(cfg.get('evaluation') or {})
        self._warned_best = False
        self.grad_clip = cfg.get('grad_clip')

        self.model = build_model(cfg.get('model')).to(self.device)
        self.train_set = build_dataset(data, 'train')
        self.train_loader = build_dataloader(self.train_set, self.samples_per_gpu,
                                             self.workers_per_gpu, self.seed, train=True)
        micro_per_epoch = len(self.train_loader)
        self.iters_per_epoch = micro_per_epoch // self.accumulate_steps
        if self.iters_per_epoch == 0:
            raise ConfigValueError(f'an epoch has {micro_per_epoch} batches of {self.samples_per_gpu} per '
                             f'GPU on {self.world_size} GPU(s), fewer than accumulate_steps='
                             f'{self.accumulate_steps}: use a bigger data.train or a smaller batch')
        self.total_iters = self.iters_per_epoch * self.max_epochs
        max_iters = (cfg.get('runner') or {}).get('max_iters')
        if max_iters:  # a cap for smoke runs: stop (save, evaluate) after this many iterations
            self.total_iters = min(self.total_iters, int(max_iters))
        self.optimizer = build_optimizer(self.model, cfg.get('optimizer') or dict(type='AdamW', lr=2e-4))
        self.scheduler = build_scheduler(self.optimizer, cfg.get('lr_config'), self.total_iters)
        self.amp = amp and self.device.type == 'cuda'
        self.scaler = torch.amp.GradScaler('cuda', enabled=self.amp)
        self.ddp_model = self._wrap_ddp(self.model)
        self.log = logger or RunLogger(work_dir, self.total_iters)
        if amp and not self.amp:
            self.log.info('--amp: automatic mixed precision needs a CUDA GPU and none is available '
                          '(torch.cuda.is_available() is False); training continues in float32')
        self.epoch = self.iter = self.inner_iter = 0
        self.best: Dict[str, Any] = {}
        self._stop_signal: Optional[str] = None
        self._val_loader = None

    def _wrap_ddp(self, model: nn.Module) -> nn.Module:
        if not is_dist():
            return model
        ids = [self.device.index] if self.device.type == 'cuda' else None
        return nn.parallel.DistributedDataParallel(
            model, device_ids=ids,
            find_unused_parameters=bool(self.cfg.get('find_unused_parameters', False)))

    # ----------------------------------------------------------------- state
    def state(self) -> Dict[str, Any]:
        """Everything a resume needs; RNG states of every rank (a collective call)."""
        rng = all_gather_object(get_rng_state())
        meta = dict(epoch=self.epoch, iter=self.iter, inner_iter=self.inner_iter, seed=self.seed,
                    world_size=self.world_size, samples_per_gpu=self.samples_per_gpu,
                    accumulate_steps=self.accumulate_steps, best=dict(self.best),
                    config=self.cfg.pretty_text, bevstack_version=__version__, time=time.time())
        return dict(meta=meta, state_dict=unwrap_model(self.model).state_dict(),
                    optimizer=self.optimizer.state_dict(), scheduler=self.scheduler.state_dict(),
                    scaler=self.scaler.state_dict(), rng=rng)

    def save(self, name: str) -> Optional[str]:
        """Write ``work_dir/name`` on rank 0 (all ranks call: the RNG gather is collective)."""
        state = self.state()
        path = os.path.join(self.work_dir, name)
        if is_main_process():
            save_checkpoint(state, path)
        barrier()
        return path

    def _link_or_save(self, src: str, dst_name: str) -> None:
        """Point ``dst_name`` at the file just written (hard link, atomic rename)."""
        if not is_main_process():
            return
        dst = os.path.join(self.work_dir, dst_name)
        tmp = f'{dst}.tmp.{os.getpid()}'
        try:
            os.link(src, tmp)
        except OSError:
            save_checkpoint(load_checkpoint(src), dst)
            return
        os.replace(tmp, dst)

    def resume(self, path: str) -> None:
        ckpt = load_checkpoint(path, map_location=self.device)
        load_model_weights(self.model, ckpt, strict=True, source=path)
        self.optimizer.load_state_dict(ckpt['optimizer'])
        self.scheduler.load_state_dict(ckpt['scheduler'])
        if ckpt.get('scaler'):
            self.scaler.load_state_dict(ckpt['scaler'])
        meta = ckpt['meta']
        self.epoch, self.iter, self.inner_iter = meta['epoch'], meta['iter'], meta['inner_iter']
        self.best = dict(meta.get('best') or {})
        dropped = self.log.truncate_records(self.iter)
        if dropped:
            self.log.info(f'metrics.jsonl: dropped {dropped} record(s) past iteration {self.iter} '
                          f'(the timeline lost with the interrupted run)')
        same_layout = (meta['world_size'], meta['samples_per_gpu'], meta['accumulate_steps']) == \
            (self.world_size, self.samples_per_gpu, self.accumulate_steps)
        if same_layout:
            set_rng_state(ckpt['rng'][self.rank])
        else:
            self.log.info('warning: world size / batch / accumulation differ from the checkpoint; '
                          'the epoch position is kept but the run will not repeat the original')
        self.log.info(f'resumed from {path}: epoch {self.epoch}, iteration {self.iter} '
                      f'({self.inner_iter}/{self.iters_per_epoch} of the epoch)')

    # --------------------------------------------------------------- signals
    def _install_signal_handlers(self):
        def handler(signum, frame):
            if self._stop_signal is not None:  # second Ctrl-C: stop now
                raise KeyboardInterrupt
            self._stop_signal = signal.Signals(signum).name
            self.log.info(f'{self._stop_signal} received: finishing this iteration, then saving '
                          f'latest.pth and exiting with code 130 (continue with --resume auto); a '
                          f'second SIGINT / SIGTERM stops at once without saving')
        previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
        return previous

    def _stop_now(self, reason: str) -> None:
        path = self.save('latest.pth')
        self.log.info(f'stopped by {reason} at iteration {self.iter} (epoch {self.epoch + 1}); '
                      f'state saved to {path}; continue with --resume auto')
        raise TrainingInterrupted(f'stopped by {reason}; saved {path}')

    # ------------------------------------------------------------- training
    def train(self) -> Dict[str, Any]:
        previous = self._install_signal_handlers()
        if self.device.type == 'cpu':
            keep_freed_memory()
        if is_main_process():
            for path in remove_stale_temp_files(self.work_dir):
                self.log.info(f'removed {path}: a checkpoint write of a process that no longer runs')
        self.log.info(f'training {type(self.model).__name__}: {self.max_epochs} epochs x '
                      f'{self.iters_per_epoch} iterations, {self.world_size} process(es), '
                      f'batch {self.samples_per_gpu}/GPU x accumulate {self.accumulate_steps}, '
                      f'device {self.device}')
        self.log.start_bar(self.iter)
        try:
            while self.epoch < self.max_epochs and self.iter < self.total_iters:
                self._train_epoch()
                if self.inner_iter < self.iters_per_epoch:  # max_iters reached inside the epoch
                    self._end_mid_epoch()
                else:
                    self._end_epoch(final=self.epoch + 1 == self.max_epochs or
                                    self.iter >= self.total_iters)
        finally:
            self.log.close_bar()
            for sig, old in previous.items():
                signal.signal(sig, old)
        self.log.info(f'done: {self.iter} iterations, best {self.best or "n/a"}')
        return dict(best=self.best, iter=self.iter, epoch=self.epoch)

    def _train_epoch(self) -> None:
        micro = self.samples_per_gpu * self.accumulate_steps
        self.train_loader.sampler.set_epoch(self.epoch, start=self.inner_iter * micro)
        data_iter = iter(self.train_loader)
        self.ddp_model.train()
        window = dict(time=0.0, data_time=0.0, n=0)
        while self.inner_iter < self.iters_per_epoch and self.iter < self.total_iters:
            t0 = time.time()
            terms, data_time = self._train_step(data_iter)
            window['time'] += time.time() - t0
            window['data_time'] += data_time
            window['n'] += 1
            self.iter += 1
            self.inner_iter += 1
            self.log.update_bar(float(sum(v for k, v in terms.items() if 'loss' in k)), self._lr())
            if self.iter % self.log_interval == 0 or self.inner_iter == self.iters_per_epoch \
                    or self.iter == self.total_iters:
                self._log_train(terms, window)
                window = dict(time=0.0, data_time=0.0, n=0)
            if any_across_ranks(self._stop_signal is not None):
                self._stop_now(self._stop_signal or 'a signal on another rank')
            if self.latest_every and self.iter % self.latest_every == 0 \
                    and self.inner_iter < self.iters_per_epoch:
                self.save('latest.pth')

    def _next_batch(self, data_iter):
        try:
            return next(data_iter)
        except StopIteration:
            raise RuntimeError('the train loader ran out of batches inside an epoch') from None
        except Exception:
            if self._stop_signal is not None:  # workers die on Ctrl-C before the main loop sees it
                self._stop_now(self._stop_signal)
            raise

    def _train_step(self, data_iter) -> Tuple[Dict[str, float], float]:
        """One optimizer step over ``accumulate_steps`` micro-batches."""
        logged: Dict[str, float] = {}
        data_time = 0.0
        for micro in range(self.accumulate_steps):
            t0 = time.time()
            batch = to_device(self._next_batch(data_iter), self.device)
            data_time += time.time() - t0
            autocast = torch.autocast('cuda', dtype=torch.float16) if self.amp \
                else contextlib.nullcontext()
            with autocast:
                total, terms = parse_losses(self.ddp_model(batch, mode='loss'))
            self._guard_finite(terms)
            last = micro == self.accumulate_steps - 1
            sync = self.ddp_model.no_sync() if is_dist() and not last else contextlib.nullcontext()
            with sync:
                self.scaler.scale(total / self.accumulate_steps).backward()
            for k, v in terms.items():
                logged[k] = logged.get(k, 0.0) + float(v.detach()) / self.accumulate_steps
        self.scaler.unscale_(self.optimizer)
        if self.grad_clip:
            clip = dict(self.grad_clip)
            norm = clip_grads(self.model.parameters(), float(clip.get('max_norm', 35)),
                              float(clip.get('norm_type', 2.0)))
            logged['grad_norm'] = float(norm)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.optimizer.zero_grad(set_to_none=True)
        self.scheduler.step()
        return logged, data_time

    def _guard_finite(self, terms: Dict[str, torch.Tensor]) -> None:
        bad = [k for k, v in terms.items() if not torch.isfinite(v.detach()).all()]
        if not any_across_ranks(bool(bad)):
            return
        names = sorted({f'{k} = {float(terms[k].detach())}' for k in bad})
        every = [n for ranks in all_gather_object(names) for n in ranks]
        path = self.save('latest.pth')
        msg = (f'non-finite loss at iteration {self.iter + 1} (epoch {self.epoch + 1}, '
               f'{self.inner_iter + 1}/{self.iters_per_epoch}): {", ".join(sorted(set(every)))}. '
               f'The last good state (after iteration {self.iter}) is in {path}. Lower the lr, '
               f'check grad_clip, or inspect the batch; resume with --resume {path}')
        self.log.info(msg)
        raise NonFiniteLossError(msg)

    def _lr(self) -> float:
        groups = self.optimizer.param_groups
        main = [g for g in groups if g.get('lr_mult', 1.0) == 1.0]
        return float((main or groups)[0]['lr'])

    def _log_train(self, terms: Dict[str, float], window: Dict[str, float]) -> None:
        terms = all_reduce_dict(terms)
        n = max(window['n'], 1)
        total = sum(v for k, v in terms.items() if 'loss' in k)
        rec = dict(mode='train', iter=self.iter, epoch=self.epoch + 1, lr=self._lr(), loss=total,
                   **terms, time=window['time'] / n, data_time=window['data_time'] / n,
                   memory_mb=peak_memory_mb(self.device))
        self.log.record(rec, self.iter)
        eta = rec['time'] * (self.total_iters - self.iter)
        parts = ' '.join(f'{k}: {v:.4f}' for k, v in terms.items())
        self.log.info(f'epoch {self.epoch + 1} iter {self.iter}/{self.total_iters} lr {rec["lr"]:.3e} '
                      f'loss {total:.4f} {parts} time {rec["time"]:.3f}s data {rec["data_time"]:.3f}s '
                      f'mem {rec["memory_mb"]:.0f}MB eta {eta / 60:.1f}min')

    # ------------------------------------------------------- epoch boundary
    def _end_epoch(self, final: bool) -> None:
        self.epoch += 1
        self.inner_iter = 0
        if self.epoch % self.ckpt_interval == 0 or final:
            path = self.save(os.path.join('checkpoints', f'epoch_{self.epoch}.pth'))
            self._link_or_save(path, 'latest.pth')
        else:
            self.save('latest.pth')
        interval = int(self.eval_cfg.get('interval', self.cfg.get('val_interval', 1)))
        if self.eval_cfg.get('metrics') and interval > 0 and \
                (self.epoch % interval == 0 or final):
            self.evaluate()

    def _end_mid_epoch(self) -> None:
        """The run's last iteration is inside an epoch: ``checkpoints/iter_<n>.pth`` (the epoch is
        not done; ``latest.pth`` keeps the position, so a longer ``max_iters`` resumes exactly)."""
        path = self.save(os.path.join('checkpoints', f'iter_{self.iter}.pth'))
        self._link_or_save(path, 'latest.pth')
        interval = int(self.eval_cfg.get('interval', self.cfg.get('val_interval', 1)))
        if self.eval_cfg.get('metrics') and interval > 0:
            self.evaluate()

    def evaluate(self) -> Dict[str, float]:
        if self._val_loader is None:
            data = self.cfg.get('data') or {}
            val_set = build_dataset(data, 'val')
            self._val_loader = build_eval_dataloader(unwrap_model(self.model), val_set,
                                                     self.samples_per_gpu, self.workers_per_gpu,
                                                     self.seed)
        metrics = build_metrics(self.eval_cfg['metrics'], self._val_loader.dataset.dataset)
        results = run_inference(unwrap_model(self.model), self._val_loader, metrics,
                                   self.device, log=self.log)
        self.log.record(dict(mode='val', iter=self.iter, epoch=self.epoch, **results), self.iter)
        headline = {k: v for k, v in results.items() if k.count('/') == 1}  # all in metrics.jsonl
        self.log.info(f'epoch {self.epoch} val: ' +
                      ', '.join(f'{k}: {v:.4f}' for k, v in (headline or results).items()))
        self._update_best(results)
        return results

    def _update_best(self, results: Dict[str, float]) -> None:
        key = self.eval_cfg.get('save_best')
        if not key:
            return
        if key not in results:  # e.g. metrics overridden without det: keep training, say so once
            if not self._warned_best:
                self.log.info(f"WARNING: evaluation.save_best='{key}' is not among the metric keys "
                              f'{sorted(results)}: no best_*.pth is kept; set evaluation.save_best '
                              f'to one of them (or None)')
                self._warned_best = True
            return
        value = results[key]
        rule = self.eval_cfg.get('rule') or ('less' if lower_is_better(key) else 'greater')
        old = self.best.get('value')
        better = old is None or (value < old if rule == 'less' else value > old)
        if not better or not math.isfinite(value):
            return
        name = f"best_{key.replace('/', '_')}.pth"
        self.best = dict(key=key, value=value, epoch=self.epoch, file=name)
        self.save(name)
        self.log.info(f'new best {key} = {value:.4f} at epoch {self.epoch}: {name}')
