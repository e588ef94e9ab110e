//! The per-edge part of EdgeConv as one operation of burn's autodiff on
//! the CPU ([`crate::edge_train`]'s kernels behind a
//! `burn_autodiff::ops::Backward`): a training step's EdgeConvs never build
//! their [B, N, k, C] edge tensors, forward or backward. Used for tensors
//! tracked on the flex device only; GPUs and inference keep their paths.
//!
//! The operation's parents are the centre and neighbour projections, the
//! second edge Linear (its factors) and its bias; the graph is data. It
//! keeps host copies of its inputs and the maximum's winners for the
//! backward (a few MB a layer, against the edge tensors' tens).

use std::cell::Cell;
use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, NodeGuard, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;

use crate::cpu::floats;
use crate::edge_train::{EdgeMaxForward, EdgeMaxWeights, edge_max_backward, edge_max_forward};

/// A float tensor of the training step's backend, with its autodiff node.
type TrackedTensor = FloatTensor<Autodiff<Flex, NoCheckpointing>>;

thread_local! {
    static FUSED: Cell<bool> = const { Cell::new(true) };
}

/// Runs `f` with this operation switched off on this thread: EdgeConv
/// trains with its tensor ops (tests and `hybridpf-train measure` compare both).
pub fn with_tensor_ops<T>(f: impl FnOnce() -> T) -> T {
    let before = FUSED.with(|c| c.replace(false));
    let out = f();
    FUSED.with(|c| c.set(before));
    out
}

/// Whether `h`'s layer takes this operation: tensors tracked by autodiff
/// (without gradient checkpointing) on the CPU device.
pub fn available(h: &Tensor<3>) -> bool {
    FUSED.with(Cell::get) && h.is_autodiff() && h.device() == Device::flex().autodiff()
}

/// The forward's inputs on the host.
#[derive(Debug)]
struct HostInputs {
    centre: Vec<f32>,
    neighbour: Vec<f32>,
    graph: Vec<i32>,
    k: usize,
    down: Option<Vec<f32>>,
    out: Vec<f32>,
    bias: Vec<f32>,
    activation: bool,
}

impl HostInputs {
    /// The parents' shapes, in [`edge_max`]'s order.
    fn shapes(&self) -> [[usize; 2]; 5] {
        let c = self.bias.len();
        let rank = self.out.len() / c;
        [
            [self.centre.len() / c, c],
            [self.neighbour.len() / c, c],
            [rank, c],
            [1, c],
            [c, rank],
        ]
    }

    fn weights(&self) -> EdgeMaxWeights<'_> {
        EdgeMaxWeights {
            down: self.down.as_deref(),
            out: &self.out,
            bias: &self.bias,
            activation: self.activation,
        }
    }
}

/// What the backward reads: the inputs and the maximum's winners.
#[derive(Debug)]
struct Saved {
    inputs: HostInputs,
    forward: EdgeMaxForward,
}

/// The backward step; `N` is 4 (centre, neighbour, out, bias) or 5 (and down).
#[derive(Debug)]
struct EdgeMaxStep<const N: usize>;

impl<const N: usize> Backward<Flex, N> for EdgeMaxStep<N> {
    type State = Arc<Saved>;

    fn backward(
        self,
        ops: Ops<Self::State, N>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let saved = ops.state;
        let inputs = &saved.inputs;
        let grad = host(grads.consume::<Flex>(&ops.node));
        let g = edge_max_backward(
            &grad,
            &saved.forward,
            &inputs.centre,
            &inputs.neighbour,
            &inputs.graph,
            inputs.k,
            &inputs.weights(),
        );
        let values = [
            Some(g.centre),
            Some(g.neighbour),
            Some(g.out),
            Some(g.bias),
            g.down,
        ];
        for ((parent, value), shape) in ops.parents.iter().zip(values).zip(inputs.shapes()) {
            if let (Some(node), Some(value)) = (parent, value) {
                grads.register::<Flex>(node.id, flex(value, shape));
            }
        }
    }
}

fn host(t: FlexTensor) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("float32 values")
}

fn flex(values: Vec<f32>, shape: [usize; 2]) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape))
}

/// `t` as an autodiff tensor of the step's backend; a plain one (a module
/// left on the plain device beside tracked inputs) joins as a constant.
fn tracked(t: Tensor<2>) -> TrackedTensor {
    let t = if t.is_autodiff() {
        t
    } else {
        Tensor::from_inner(t)
    };
    t.try_into_primitive::<Autodiff<Flex, NoCheckpointing>>()
        .expect("a tensor on the flex device (checked by `available`)")
}

/// `act(max_j W_out·[W_down·]ReLU(centre_i + neighbour_j) + bias)` per point
/// i over its k neighbours j: `centre` [R, C], `neighbour` [M, C], `graph`
/// [R·k] rows of `neighbour`, `down` [C, rank], `out` [rank or C, C],
/// `bias` [C] (1-D, reshaped to [1, C] for the gradient's shape) → [R, C].
/// The same values and gradients as [`crate::edge_train::edge_max_tensor_ops`].
#[allow(clippy::too_many_arguments)]
pub fn edge_max(
    centre: Tensor<2>,
    neighbour: Tensor<2>,
    graph: Vec<i32>,
    k: usize,
    down: Option<Tensor<2>>,
    out: Tensor<2>,
    bias: Tensor<1>,
    activation: bool,
) -> Tensor<2> {
    let [rows, c] = centre.dims();
    let bias = bias.reshape([1, c]);
    let inputs = HostInputs {
        centre: floats(centre.clone()),
        neighbour: floats(neighbour.clone()),
        graph,
        k,
        down: down.clone().map(floats),
        out: floats(out.clone()),
        bias: floats(bias.clone()),
        activation,
    };
    let forward = edge_max_forward(
        &inputs.centre,
        &inputs.neighbour,
        &inputs.graph,
        k,
        &inputs.weights(),
    );
    let output = flex(forward.values.clone(), [rows, c]);
    let saved = Saved { inputs, forward };
    let parents = [
        tracked(centre),
        tracked(neighbour),
        tracked(out),
        tracked(bias),
    ];
    let result = match down.map(tracked) {
        Some(down) => {
            let [a, b, o, s] = &parents;
            finish(
                EdgeMaxStep::<5>,
                [a.node(), b.node(), o.node(), s.node(), down.node()],
                saved,
                output,
            )
        }
        None => finish(
            EdgeMaxStep::<4>,
            parents.each_ref().map(|p| p.node()),
            saved,
            output,
        ),
    };
    // The inputs' tensors outlive the registration of the step (their guards').
    drop(parents);
    Tensor::from_primitive::<Autodiff<Flex, NoCheckpointing>>(result)
}

fn finish<const N: usize>(
    step: EdgeMaxStep<N>,
    nodes: [NodeGuard; N],
    saved: Saved,
    output: FlexTensor,
) -> TrackedTensor {
    match step
        .prepare::<NoCheckpointing>(nodes)
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish(Arc::new(saved), output),
        OpsKind::UnTracked(prep) => prep.finish(output),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn available_for_tracked_cpu_tensors_only() {
        let shape = [1, 2, 3];
        let tracked = Tensor::<3>::zeros(shape, &Device::flex().autodiff());
        assert!(available(&tracked));
        assert!(!with_tensor_ops(|| available(&tracked)));
        assert!(!available(&Tensor::<3>::zeros(shape, &Device::flex())));
    }
}
