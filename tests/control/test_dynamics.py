"""control.dynamics.parameter_versions: the key a controller and TileRollout compare every period."""

import torch

from control.dynamics import parameter_versions


class _Net(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.a = torch.nn.Linear(3, 4)
        self.inner = torch.nn.Sequential(torch.nn.Linear(4, 4), torch.nn.Tanh(), torch.nn.Linear(4, 2))
        self.register_buffer("scale", torch.ones(3))


class _Wrapper:
    def __init__(self, model):
        self.model = model


def _all_tensors(module):
    return {(t.data_ptr(), t._version) for t in (*module.parameters(), *module.buffers())}


def test_the_key_covers_every_parameter_and_buffer_once_and_is_stable():
    net = _Net()
    net.shared = torch.nn.Linear(4, 4)
    net.inner[0] = net.shared  # one module under two names: its tensors count once
    key = parameter_versions(net)
    assert len(key) == len(set(key)) == len(_all_tensors(net))
    assert set(key) == _all_tensors(net)
    assert parameter_versions(net) == key
    assert parameter_versions(_Wrapper(_Wrapper(net))) == key  # through wrappers holding .model
    assert parameter_versions(object()) == ()


def test_the_key_changes_with_in_place_edits_new_storage_buffers_and_replaced_parameters():
    net = _Net()
    keys = [parameter_versions(net)]
    with torch.no_grad():
        net.inner[2].weight.mul_(2.0)  # an optimiser step
    keys.append(parameter_versions(net))
    net.load_state_dict(_Net().state_dict())
    keys.append(parameter_versions(net))
    net.scale.add_(1.0)  # a normalisation buffer
    keys.append(parameter_versions(net))
    net.double()  # new storage
    keys.append(parameter_versions(net))
    net.inner[0].bias = torch.nn.Parameter(torch.zeros(4, dtype=torch.float64))  # a replaced parameter
    keys.append(parameter_versions(net))
    net.inner.append(torch.nn.Linear(2, 2))  # a new layer
    keys.append(parameter_versions(net))
    assert len(set(keys)) == len(keys)
