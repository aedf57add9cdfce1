//! `poise ros2 param set NAME VALUE`: a ROS 2 parameter client (rcl_interfaces
//! SetParameters, as `ros2 param set` sends it) for a machine without ROS, and the client
//! the tests set the bridge's parameters with.

use crate::args::{Ros2Error, Settings};
use crate::bridge::context;
use ros2_client::rcl_interfaces::{SetParametersRequest, SetParametersResponse};
use ros2_client::{
    Name, NodeName, NodeOptions, Parameter, ParameterValue, QosProfile, ServiceMapping,
    ServiceTypeName, qos::History,
};
use std::time::{Duration, Instant};

/// How long to wait for the node's service and then for its answer.
const WAIT: Duration = Duration::from_secs(10);

/// A value as `ros2 param set` reads it: `true`/`false`, a number, `[a, b, …]` of
/// numbers, else a string.
pub fn parse_value(text: &str) -> ParameterValue {
    let t = text.trim();
    match t {
        "true" => return ParameterValue::Boolean(true),
        "false" => return ParameterValue::Boolean(false),
        _ => {}
    }
    if let Ok(x) = t.parse::<f64>() {
        return ParameterValue::Double(x);
    }
    if let Some(inner) = t.strip_prefix('[').and_then(|r| r.strip_suffix(']')) {
        let xs: Result<Vec<f64>, _> = inner
            .split(',')
            .map(str::trim)
            .filter(|x| !x.is_empty())
            .map(str::parse::<f64>)
            .collect();
        if let Ok(xs) = xs {
            return ParameterValue::DoubleArray(xs);
        }
    }
    ParameterValue::String(t.to_string())
}

/// What the node answered.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer {
    /// Whether the node took the value.
    pub successful: bool,
    /// Its reason when not.
    pub reason: String,
}

/// Set `name` to `value` on the node `s.namespace` names, through its set_parameters
/// service.
///
/// # Errors
/// [`Ros2Error::Dds`] when DDS cannot start, the service does not appear or does not answer
/// within 10 s.
pub fn set(s: &Settings, name: &str, value: ParameterValue) -> Result<Answer, Ros2Error> {
    let ctx = context(s)?;
    let mut node = ctx
        .new_node(
            NodeName::new("/", &format!("poise_param_{}", std::process::id()))
                .map_err(|e| Ros2Error::dds("the parameter client's node", e))?,
            NodeOptions::new()
                .enable_rosout(false)
                .start_parameter_services(false),
        )
        .map_err(|e| Ros2Error::dds("the parameter client's node", format!("{e:?}")))?;
    let spinner = node
        .spinner()
        .map_err(|e| Ros2Error::dds("the node's spinner", e))?;
    std::thread::spawn(move || futures::executor::block_on(spinner.spin()));
    let service = format!("{}/set_parameters", s.namespace);
    let qos = QosProfile::publisher_default().history(History::KeepLast { depth: 1 });
    let client = node
        .create_client::<SetParametersRequest, SetParametersResponse>(
            ServiceMapping::Enhanced,
            &Name::new(&s.namespace, "set_parameters").map_err(|e| Ros2Error::dds(&service, e))?,
            &ServiceTypeName::new("rcl_interfaces", "SetParameters"),
            qos.clone(),
            qos,
        )
        .map_err(|e| Ros2Error::dds(&service, e))?;
    // The service's matching, or the deadline, whichever comes first.
    let (timeout_tx, timeout_rx) = futures::channel::oneshot::channel::<()>();
    std::thread::spawn(move || {
        std::thread::sleep(WAIT);
        let _ = timeout_tx.send(());
    });
    let matched = futures::executor::block_on(async {
        let wait = std::pin::pin!(client.wait_for_service(&node));
        matches!(
            futures::future::select(wait, timeout_rx).await,
            futures::future::Either::Left(_)
        )
    });
    if !matched {
        return Err(Ros2Error::dds(
            &service,
            format!(
                "no such service within {} s on domain {} (is poise ros2 running there?)",
                WAIT.as_secs(),
                s.domain_id
            ),
        ));
    }
    let id = client
        .send_request(SetParametersRequest {
            parameter: vec![
                Parameter {
                    name: name.to_string(),
                    value,
                }
                .into(),
            ],
        })
        .map_err(|e| Ros2Error::dds(&service, format!("{e:?}")))?;
    let t0 = Instant::now();
    while t0.elapsed() < WAIT {
        match client.receive_response() {
            Ok(Some((got, resp))) if got == id => {
                let r = resp
                    .results
                    .first()
                    .ok_or_else(|| Ros2Error::dds(&service, "an answer with no result"))?;
                return Ok(Answer {
                    successful: r.successful,
                    reason: r.reason.clone(),
                });
            }
            Ok(_) => std::thread::sleep(Duration::from_millis(10)),
            Err(e) => return Err(Ros2Error::dds(&service, format!("{e:?}"))),
        }
    }
    Err(Ros2Error::dds(
        &service,
        format!("no answer within {} s", WAIT.as_secs()),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_read_as_ros2_param_set_reads_them() {
        assert_eq!(parse_value("true"), ParameterValue::Boolean(true));
        assert_eq!(parse_value("-0.5"), ParameterValue::Double(-0.5));
        assert_eq!(
            parse_value("[-0.3, -5.2,-0.1 , -0.46]"),
            ParameterValue::DoubleArray(vec![-0.3, -5.2, -0.1, -0.46])
        );
        assert_eq!(
            parse_value("bessel"),
            ParameterValue::String("bessel".into())
        );
    }
}
